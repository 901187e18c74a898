"""Multicopter dynamics of the simulated autopilot: delayed velocity and yaw-rate targets, a PI(D) velocity loop
against linear drag (PX4 + SIH) or a jerk- and acceleration-limited one (ArduCopter), and a yaw-rate loop that is
first order (PX4) or second order with overshoot (ArduCopter). Parameter sets fitted to recorded real traces.

Pure: `step(truth, target, params, dt_s) -> truth`. Used by the simulated autopilot and the closed-loop harness.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from flight.control.frames import body_to_ned, ned_to_body
from flight.control.history import wrap_deg

Vec3 = tuple[float, float, float]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class VehicleParams:
    """Physical limits and loop shapes of the simulated multicopter.

    Horizontal (and, with the vert_ gains, vertical) velocity loop, per axis of the heading frame (forward, right;
    the lat_ fields give the right axis its own gains and drag) with the integrator kept in NED:
      a_des = vel_p * (v_t - v) + vel_i * integral(v_t - v) - vel_d * dv/dt, clipped to the acceleration limit
      (the integrator then unwinds by PX4's tracking anti-windup, 2 / vel_p per m/s^2 clipped off),
      then rate-limited by the jerk limit and lagged by accel_tau_s (attitude response);
      dv/dt = a - drag * v.
    With vel_p = 1 / tau, vel_i = vel_d = drag = 0, no jerk limit and no lag this is a first-order response.
    v_t is the target as it was `*_delay_s` ago (estimator + attitude lag seen as a transport delay).
    """

    velocity_tau_s: float = 0.35  # legacy first-order time constant (used when vel_p_1_s is 0)
    vel_p_1_s: float = 0.0  # P: m/s^2 of acceleration per m/s of velocity error (0 = 1 / velocity_tau_s)
    vel_i_1_s2: float = 0.0  # I: m/s^2 per m of integrated velocity error
    vel_d: float = 0.0  # D on the measured acceleration, s
    drag_1_s: float = 0.0  # linear drag: m/s^2 of deceleration per m/s (SIH_KDV / SIH_MASS)
    drag_quad_1_m: float = 0.0  # quadratic drag: m/s^2 per (m/s)^2 of horizontal speed
    lat_vel_p_1_s: float = 0.0  # lateral (body right) axis: its own P (0 = as forward)
    lat_vel_i_1_s2: float = 0.0  # ... its own I (0 = as forward)
    lat_drag_1_s: float = 0.0  # ... its own linear drag (0 = as forward)
    max_jerk_m_s3: float = math.inf  # rate limit of the horizontal acceleration
    accel_tau_s: float = 0.0  # first-order lag of the achieved acceleration (attitude loop)
    horizontal_delay_s: float = 0.0
    max_accel_m_s2: float = 4.0  # horizontal acceleration limit (commanded part)
    vert_p_1_s: float = 0.0  # vertical loop P (0 = 1 / velocity_tau_s)
    vert_i_1_s2: float = 0.0
    max_vert_jerk_m_s3: float = math.inf
    vertical_delay_s: float = 0.0
    max_vert_accel_m_s2: float = 2.5
    max_horizontal_speed_m_s: float = 12.0
    max_vertical_speed_m_s: float = 3.0
    yaw_tau_s: float = 0.15  # first-order time constant of the yaw-rate loop (when yaw_zeta is 0)
    yaw_wn_rad_s: float = 0.0  # second-order yaw-rate loop: natural frequency (0 = first order)
    yaw_zeta: float = 0.0  # ... and damping (ArduCopter's ~22 % overshoot: 0.43)
    yaw_rate_gain: float = 1.0  # steady yaw rate per commanded yaw rate (PX4 settles 5-8 % low)
    yaw_delay_s: float = 0.0
    max_yaw_rate_deg_s: float = 120.0  # cap on the commanded yaw rate (ArduCopter ATC_SLEW_YAW 60 deg/s)
    max_yaw_accel_deg_s2: float = 360.0
    reported_vd_bias_m_s: float = 0.0  # estimator bias of the vertical velocity (PX4 EKF + SIH: +0.09..0.17)
    battery_capacity_wh: float = 60.0
    battery_hover_power_w: float = 180.0
    battery_idle_power_w: float = 3.0
    battery_full_v: float = 16.8
    battery_empty_v: float = 13.6
    tilt_per_accel_deg: float = 5.7  # roll/pitch (deg) per m/s^2 of horizontal control acceleration

    @property
    def max_delay_s(self) -> float:
        return max(self.horizontal_delay_s, self.vertical_delay_s, self.yaw_delay_s)


@dataclass(frozen=True)
class LoopState:
    """Inner-loop memory of the vehicle: recent targets (for the delays), integrators, achieved accelerations."""

    targets: tuple[tuple[float, VelocityTarget], ...] = ()  # (time received, target), oldest first
    accel_ned: Vec3 = _ZERO3  # control acceleration (before drag)
    net_accel_ned: Vec3 = _ZERO3  # dv/dt of the last step
    vel_int_ned: Vec3 = _ZERO3
    yaw_accel_deg_s2: float = 0.0


@dataclass(frozen=True)
class VehicleTruth:
    """The simulated vehicle's true state; NED with z down, the ground at down_m = 0."""

    time_s: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    yaw_deg: float = 0.0  # heading in [0, 360)
    yaw_rate_deg_s: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    armed: bool = False
    battery_frac: float = 1.0
    loop: LoopState = field(default_factory=LoopState, repr=False, compare=False)

    @property
    def altitude_m(self) -> float:
        return -self.down_m

    @property
    def in_air(self) -> bool:
        return self.armed and self.down_m < -0.05


@dataclass(frozen=True)
class VelocityTarget:
    """What the autopilot's velocity controller is asked for, in NED, plus a yaw rate (clockwise positive)."""

    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    yaw_rate_deg_s: float = 0.0


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def _finite_or_zero(value: float) -> float:
    return value if math.isfinite(value) else 0.0


def _limit2(x: float, y: float, limit: float) -> tuple[float, float]:
    norm = math.hypot(x, y)
    if norm > limit:
        return x * limit / norm, y * limit / norm
    return x, y


def _delayed(targets: tuple[tuple[float, VelocityTarget], ...], now_s: float, delay_s: float,
             fallback: VelocityTarget) -> VelocityTarget:
    """The newest target received at least delay_s ago (fallback when none is that old yet)."""
    chosen = fallback
    for received_s, target in targets:
        if received_s <= now_s - delay_s + 1e-9:
            chosen = target
        else:
            break
    return chosen


def _sanitize(target: VelocityTarget, params: VehicleParams) -> VelocityTarget:
    vn_t = _finite_or_zero(target.vn_m_s)
    ve_t = _finite_or_zero(target.ve_m_s)
    vn_t, ve_t = _limit2(vn_t, ve_t, params.max_horizontal_speed_m_s)
    vd_t = _clamp(_finite_or_zero(target.vd_m_s), params.max_vertical_speed_m_s)
    yr_t = _clamp(_finite_or_zero(target.yaw_rate_deg_s), params.max_yaw_rate_deg_s)
    return VelocityTarget(vn_t, ve_t, vd_t, yr_t)


def _axis_accel(error: float, integral: float, prev_net_accel: float, p: float, i: float, d: float) -> float:
    return p * error + i * integral - d * prev_net_accel


def _horizontal_axes(params: VehicleParams, p_h: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(P, I, linear drag) of the forward and the right axis."""
    fwd = (p_h, params.vel_i_1_s2, params.drag_1_s)
    right = (params.lat_vel_p_1_s or p_h, params.lat_vel_i_1_s2 or params.vel_i_1_s2, params.lat_drag_1_s or params.drag_1_s)
    return fwd, right


def _horizontal_accel(err_ned: tuple[float, float], integ_ned: tuple[float, float], prev_ned: tuple[float, float],
                      axes: tuple[tuple[float, float, float], ...], params: VehicleParams, yaw_deg: float,
                      dt_s: float) -> tuple[float, float, float, float]:
    """The horizontal loop in the heading frame: (a_n, a_e, new integral n, e), the acceleration clipped to the
    limit and the integrator advanced (clamped, and unwound by the clipped part as PX4's tracking anti-windup)."""
    err = ned_to_body(*err_ned, yaw_deg)
    integ = list(ned_to_body(*integ_ned, yaw_deg))
    prev = ned_to_body(*prev_ned, yaw_deg)
    for k, (_, i, _) in enumerate(axes):
        if i > 0:
            integ[k] += err[k] * dt_s
    raw = [_axis_accel(err[k], integ[k], prev[k], p, i, params.vel_d) for k, (p, i, _) in enumerate(axes)]
    lim = _limit2(raw[0], raw[1], params.max_accel_m_s2)
    for k, (p, i, _) in enumerate(axes):
        if i > 0:
            integ[k] = _clamp(integ[k] - 2.0 / p * (raw[k] - lim[k]) * dt_s, params.max_accel_m_s2 / i)
    an, ae = body_to_ned(lim[0], lim[1], yaw_deg)
    int_n, int_e = body_to_ned(integ[0], integ[1], yaw_deg)
    return an, ae, int_n, int_e


def step(truth: VehicleTruth, target: VelocityTarget, params: VehicleParams, dt_s: float) -> VehicleTruth:
    """Advance the vehicle by dt_s. A disarmed vehicle on the ground does not move."""
    if dt_s <= 0:
        return truth
    if not truth.armed:
        target = VelocityTarget()
    target = _sanitize(target, params)
    now = truth.time_s + dt_s
    loop = truth.loop
    # delays: keep the targets of the last max_delay_s (plus the one in force before them)
    history = loop.targets + ((now, target),)
    horizon = now - params.max_delay_s - 1e-9
    while len(history) > 1 and history[1][0] <= horizon:
        history = history[1:]
    applied_h = _delayed(history, now, params.horizontal_delay_s, history[0][1])
    applied_v = _delayed(history, now, params.vertical_delay_s, history[0][1])
    applied_y = _delayed(history, now, params.yaw_delay_s, history[0][1])

    p_h = params.vel_p_1_s or 1.0 / params.velocity_tau_s
    p_v = params.vert_p_1_s or 1.0 / params.velocity_tau_s
    v = (truth.vn_m_s, truth.ve_m_s, truth.vd_m_s)
    # The vertical loop works on the estimate: with a biased estimate the vehicle drifts (PX4 + SIH climbs).
    v_est_d = truth.vd_m_s + (params.reported_vd_bias_m_s if truth.in_air else 0.0)
    err = (applied_h.vn_m_s - v[0], applied_h.ve_m_s - v[1], applied_v.vd_m_s - v_est_d)
    a_max = params.max_accel_m_s2
    integ = list(loop.vel_int_ned)
    if params.vert_i_1_s2 > 0:
        integ[2] = _clamp(integ[2] + err[2] * dt_s, params.max_vert_accel_m_s2 / params.vert_i_1_s2)
    prev = loop.net_accel_ned
    axes = _horizontal_axes(params, p_h)
    an, ae, integ[0], integ[1] = _horizontal_accel((err[0], err[1]), (integ[0], integ[1]), (prev[0], prev[1]),
                                                   axes, params, truth.yaw_deg, dt_s)
    ad = _axis_accel(err[2], integ[2], prev[2], p_v, params.vert_i_1_s2, 0.0)
    # without lag, jerk limit or drag this is the legacy first-order step (never past the target in one step)
    simple = params.accel_tau_s <= 0 and axes[0][2] <= 0 and axes[1][2] <= 0 and params.drag_quad_1_m <= 0
    if simple and p_h * dt_s > 1.0:
        an, ae = err[0] / dt_s, err[1] / dt_s
    if simple and p_v * dt_s > 1.0:
        ad = err[2] / dt_s
    an, ae = _limit2(an, ae, a_max)
    ad = _clamp(ad, params.max_vert_accel_m_s2)
    a0 = loop.accel_ned
    if math.isfinite(params.max_jerk_m_s3):
        dn, de = _limit2(an - a0[0], ae - a0[1], params.max_jerk_m_s3 * dt_s)
        an, ae = a0[0] + dn, a0[1] + de
    if math.isfinite(params.max_vert_jerk_m_s3):
        ad = a0[2] + _clamp(ad - a0[2], params.max_vert_jerk_m_s3 * dt_s)
    if params.accel_tau_s > 0:
        g = min(1.0, dt_s / params.accel_tau_s)
        an, ae = a0[0] + (an - a0[0]) * g, a0[1] + (ae - a0[1]) * g
    quad = params.drag_quad_1_m * math.hypot(v[0], v[1])
    v_f, v_r = ned_to_body(v[0], v[1], truth.yaw_deg)
    drag_n, drag_e = body_to_ned((axes[0][2] + quad) * v_f, (axes[1][2] + quad) * v_r, truth.yaw_deg)
    net = (an - drag_n, ae - drag_e, ad)
    vn = v[0] + net[0] * dt_s
    ve = v[1] + net[1] * dt_s
    vd = v[2] + net[2] * dt_s

    north = truth.north_m + 0.5 * (truth.vn_m_s + vn) * dt_s
    east = truth.east_m + 0.5 * (truth.ve_m_s + ve) * dt_s
    down = truth.down_m + 0.5 * (truth.vd_m_s + vd) * dt_s
    on_ground = False
    if down >= 0.0:  # the ground
        down = 0.0
        vd = min(vd, 0.0)
        if not (vd < 0):
            vn, ve = 0.0, 0.0
            on_ground = True

    # yaw-rate loop
    yr_t = applied_y.yaw_rate_deg_s * params.yaw_rate_gain
    if down == 0.0 and truth.down_m == 0.0:
        yr_t = 0.0  # no yawing while sitting on the ground
    r = truth.yaw_rate_deg_s
    if params.yaw_wn_rad_s > 0:
        wn, zeta = params.yaw_wn_rad_s, params.yaw_zeta
        rdot = loop.yaw_accel_deg_s2
        rddot = wn * wn * (yr_t - r) - 2.0 * zeta * wn * rdot
        rdot = _clamp(rdot + rddot * dt_s, params.max_yaw_accel_deg_s2)
        yaw_acc = rdot
    else:
        beta = min(1.0, dt_s / params.yaw_tau_s)
        yaw_acc = _clamp((yr_t - r) * beta / dt_s, params.max_yaw_accel_deg_s2)
    yaw_rate = r + yaw_acc * dt_s
    yaw = (truth.yaw_deg + 0.5 * (r + yaw_rate) * dt_s) % 360.0

    # Tilt follows the control acceleration in the body frame (pitch forward negative, as in aviation).
    a_fwd, a_right = ned_to_body(an, ae, yaw)
    pitch = -params.tilt_per_accel_deg * a_fwd
    roll = params.tilt_per_accel_deg * a_right

    airborne = down < -0.05
    power = params.battery_hover_power_w if (truth.armed and airborne) else params.battery_idle_power_w
    battery = max(0.0, truth.battery_frac - power * dt_s / 3600.0 / params.battery_capacity_wh)

    if on_ground or not truth.armed:
        new_loop = LoopState(targets=history)
        if on_ground:
            pitch = roll = 0.0
    else:
        new_loop = LoopState(targets=history, accel_ned=(an, ae, ad), net_accel_ned=net,
                             vel_int_ned=(integ[0], integ[1], integ[2]), yaw_accel_deg_s2=yaw_acc)
    return replace(
        truth,
        time_s=now,
        north_m=north,
        east_m=east,
        down_m=down,
        vn_m_s=vn,
        ve_m_s=ve,
        vd_m_s=vd,
        yaw_deg=yaw,
        yaw_rate_deg_s=yaw_rate,
        roll_deg=roll,
        pitch_deg=pitch,
        battery_frac=battery,
        loop=new_loop,
    )


def reported_vd_m_s(truth: VehicleTruth, params: VehicleParams) -> float:
    """The vertical velocity the estimator reports in flight (biased where the real estimator is)."""
    return truth.vd_m_s + (params.reported_vd_bias_m_s if truth.in_air else 0.0)


def battery_voltage_v(truth: VehicleTruth, params: VehicleParams) -> float:
    return params.battery_empty_v + (params.battery_full_v - params.battery_empty_v) * truth.battery_frac


# Fitted to the recorded step responses in ../shared/reference/autopilot_traces (docs/sim_autopilot.md, checked by
# tests/flight/sim/test_sim_traces.py). PX4 + SIH: a PI(D) velocity loop with PX4's own P (MPC_XY_VEL_P_ACC 1.8) and an
# integrator near its I (0.4) against linear drag (SIH_KDV / SIH_MASS = 1 /s; fitted 0.67 /s, nearly linear), which
# is why 4-5 s steps end at 78-86 % of the command while the integrator still reaches it given time (5 m/s: 98 %
# after 20 s; top speed 5.8 m/s). The acceleration limit (4.4 m/s^2) slows the 5 m/s onset; tracking anti-windup
# unwinds the integrator while braking. The lateral (body right) axis is fitted its own, weaker integrator and more
# drag: the real right step plateaus at 78-81 % where forward reaches 85-86 % (runs A and B).
PX4_VEHICLE = VehicleParams(
    vel_p_1_s=1.8,
    vel_i_1_s2=0.35,
    vel_d=0.05,
    drag_1_s=0.67,
    drag_quad_1_m=0.014,
    lat_vel_i_1_s2=0.15,
    lat_drag_1_s=0.88,
    accel_tau_s=0.08,
    horizontal_delay_s=0.17,
    max_accel_m_s2=4.4,
    vert_p_1_s=3.2,
    vertical_delay_s=0.21,
    max_vert_accel_m_s2=3.0,
    yaw_tau_s=0.31,
    yaw_rate_gain=0.954,
    yaw_delay_s=0.11,
    max_yaw_rate_deg_s=200.0,
    max_yaw_accel_deg_s2=180.0,
    reported_vd_bias_m_s=0.13,
)

# ArduCopter SITL: jerk- and acceleration-limited velocity shaping (PSC_JERK_XY 5 m/s^3, WPNAV_ACCEL 2.5 m/s^2),
# GUIDED yaw rate capped at ATC_SLEW_YAW = 60 deg/s, yaw-rate steps overshooting ~22 %.
ARDUPILOT_VEHICLE = VehicleParams(
    vel_p_1_s=2.5,
    max_jerk_m_s3=6.0,
    horizontal_delay_s=0.15,
    max_accel_m_s2=2.5,
    vert_p_1_s=4.0,
    max_vert_jerk_m_s3=8.0,
    vertical_delay_s=0.1,
    max_vert_accel_m_s2=1.0,
    yaw_wn_rad_s=6.3,
    yaw_zeta=0.4,
    yaw_delay_s=0.06,
    max_yaw_rate_deg_s=60.0,
    max_yaw_accel_deg_s2=210.0,
)


def top_speed_m_s(params: VehicleParams) -> float:
    """Steady horizontal speed the vehicle can hold: where drag eats the whole acceleration limit (pure)."""
    a, b, c = params.drag_quad_1_m, params.drag_1_s, -params.max_accel_m_s2
    if a > 0:
        v = (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    elif b > 0:
        v = -c / b
    else:
        v = math.inf
    return min(v, params.max_horizontal_speed_m_s)


def vehicle_params_for(autopilot: str) -> VehicleParams:
    """The fitted vehicle of a personality ("px4" or "ardupilot")."""
    if autopilot == "ardupilot":
        return ARDUPILOT_VEHICLE
    if autopilot == "px4":
        return PX4_VEHICLE
    raise ValueError(f"autopilot={autopilot!r}: no fitted vehicle; allowed: px4, ardupilot")


__all__ = [
    "ARDUPILOT_VEHICLE",
    "PX4_VEHICLE",
    "LoopState",
    "VehicleParams",
    "VehicleTruth",
    "VelocityTarget",
    "battery_voltage_v",
    "reported_vd_m_s",
    "step",
    "top_speed_m_s",
    "vehicle_params_for",
    "wrap_deg",
]

"""Closed-loop harness for the follow controller: kinematic vehicle, a point target on the ground, an ideal
pinhole camera; frames at a set rate and latency. Used by tests, by the stability margins (flight/sim/margins.py)
and by `followme bench control [--json]` (flight/sim/control_bench.py).

Everything runs in simulated time (no sleeps, no sockets); a 30 s scenario takes well under a second.
"""
from __future__ import annotations

import logging
import math
import random
from collections import deque
from dataclasses import dataclass, field, replace
from itertools import pairwise

from flight.control import controller as ctl
from flight.control.follow_config import FollowConfig
from flight.control.frames import body_to_camera, body_to_ned, ned_to_body
from flight.control.history import yaw_at
from flight.control.safety import within_limits
from flight.control.types import CameraModel, FlightMode, Observation, VehicleState, VelocityBodyCmd
from flight.sim.vehicle import (
    VehicleParams,
    VehicleTruth,
    VelocityTarget,
)
from flight.sim.vehicle import step as vehicle_step

log = logging.getLogger(__name__)

LOST_SCORE = 0.05  # the score the harness's "tracker" reports while the target is hidden


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run. The target starts `follow_distance_m` straight ahead of the vehicle."""

    name: str
    kind: str  # "yaw_step" | "follow" | "lost"
    duration_s: float = 30.0
    path: str = "straight"  # "static" | "straight" | "circle"
    speed_m_s: float = 0.0  # target cruise speed
    accel_m_s2: float = 1.0  # target acceleration from rest to cruise speed
    circle_radius_m: float = 0.0  # circle path: radius (the target turns right, clockwise seen from above)
    target_height_m: float = 1.7  # walking person; a car is lower and wider
    target_width_m: float = 0.6
    target_depth_m: float = 0.0  # extent along the line of sight (a car ~4): the box is of its near edge, so a
    #                              ground-range estimate reads half of it short of the target's position
    obs_rate_hz: float = 30.0  # tracker output rate
    latency_s: float = 0.0  # capture -> controller delay of each frame
    step_deg: float = 0.0  # yaw_step: the target jumps this far to the right (bearing) at step_at_s
    step_at_s: float = 1.0
    lost_at_s: float = math.nan  # lost: frames captured in [lost_at_s, lost_at_s + lost_for_s) score LOST_SCORE
    lost_for_s: float = 0.0
    eval_from_s: float = 5.0  # range / centre targets hold from this time on


def _scenarios() -> dict[str, Scenario]:
    walk = {"speed_m_s": 1.5, "accel_m_s2": 1.0, "target_height_m": 1.7, "target_width_m": 0.6}
    drive = {"speed_m_s": 5.0, "accel_m_s2": 2.0, "target_height_m": 1.5, "target_width_m": 1.8}
    out = [Scenario("yaw_step", "yaw_step", duration_s=8.0, path="static", step_deg=30.0, step_at_s=1.0)]
    # Straight drives last 18 s: at 5 m/s a longer one would reach the default 100 m geofence, which then (rightly)
    # stops the vehicle.
    for label, motion, radius in (("walk", walk, 12.0), ("drive", drive, 30.0)):
        out.append(Scenario(f"{label}_straight", "follow", path="straight", duration_s=18.0 if label == "drive"
                            else 30.0, **motion))
        out.append(Scenario(f"{label}_circle", "follow", path="circle", circle_radius_m=radius, **motion))
    for label, motion, radius in (("walk", walk, 12.0), ("drive", drive, 30.0)):
        slow = {"obs_rate_hz": 10.0, "latency_s": 0.15}
        out.append(Scenario(f"{label}_straight_lat150_10hz", "follow", path="straight",
                            duration_s=18.0 if label == "drive" else 30.0, **motion, **slow))
        out.append(Scenario(f"{label}_circle_lat150_10hz", "follow", path="circle", circle_radius_m=radius,
                            **motion, **slow))
    out.append(Scenario("yaw_step_lat150_10hz", "yaw_step", duration_s=8.0, path="static", step_deg=30.0,
                        obs_rate_hz=10.0, latency_s=0.15))
    out.append(Scenario("lost_2s", "lost", duration_s=20.0, lost_at_s=5.0, lost_for_s=2.0, **walk))
    out.append(Scenario("lost_20s", "lost", duration_s=35.0, lost_at_s=5.0, lost_for_s=20.0, **walk))
    return {s.name: s for s in out}


SCENARIOS: dict[str, Scenario] = _scenarios()


@dataclass(frozen=True)
class HarnessSetup:
    """The world around the scenario: vehicle, camera, rates."""

    camera: CameraModel = field(default_factory=CameraModel)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    altitude_m: float = 6.0  # starting (lock-on) altitude
    control_rate_hz: float = 50.0  # controller / setpoint rate
    vehicle_substeps: int = 2  # kinematic integration steps per control tick
    box_noise_frac: float = 0.0  # std-dev of Gaussian jitter on each box edge, fraction of the image size
    # a tracker settling after lock-on (SGDViT in the demo: the box bottom sinks ~4.5 px of 360 in its first second):
    # the bottom edge moves down by this fraction of the image height, linearly over box_settle_s, then stays
    box_settle_frac: float = 0.0
    box_settle_s: float = 1.0
    seed: int = 0  # of that jitter (runs are deterministic)
    command_delay_s: float = 0.0  # extra setpoint -> vehicle delay the controller knows nothing of (margins)


@dataclass(frozen=True)
class TraceRow:
    """One control tick, for plots and for the metrics."""

    time_s: float
    range_m: float
    center_err_frac: float  # signed: (box centre x - 0.5), fraction of the image width
    bearing_deg: float  # true horizontal bearing of the target from the heading (right positive)
    cmd: VelocityBodyCmd
    phase: str
    diagnostics: dict[str, float] = field(default_factory=dict)  # the controller's, this tick
    outrun: bool = False  # ControlStatus.outrun: the controller says the target outruns the vehicle
    vehicle_ne_m: tuple[float, float] = (math.nan, math.nan)  # the vehicle's true position (orbit rate, plots)


@dataclass
class ScenarioResult:
    scenario: Scenario
    metrics: dict[str, object]
    trace: list[TraceRow]
    transitions: list[tuple[float, str, str, str]]  # (time, from, to, reason)
    requested_actions: list[tuple[float, str]]


def _target_ne(sc: Scenario, follow_distance_m: float, t_s: float) -> tuple[float, float]:
    """Target position (north, east); it starts at (follow_distance_m, 0) heading north."""
    if sc.path == "static":
        if sc.step_deg and t_s >= sc.step_at_s:
            a = math.radians(sc.step_deg)
            return follow_distance_m * math.cos(a), follow_distance_m * math.sin(a)
        return follow_distance_m, 0.0
    v, a = sc.speed_m_s, max(1e-6, sc.accel_m_s2)
    t_ramp = v / a
    s = 0.5 * a * t_s * t_s if t_s < t_ramp else 0.5 * a * t_ramp * t_ramp + v * (t_s - t_ramp)
    if sc.path == "circle":
        r = sc.circle_radius_m
        phi = s / r
        return follow_distance_m + r * math.sin(phi), r - r * math.cos(phi)
    return follow_distance_m + s, 0.0


def _to_camera(truth: VehicleTruth, n: float, e: float, d: float, camera: CameraModel) -> tuple[float, float, float]:
    """NED point -> camera frame (x right, y down in the image, z along the optical axis). Level camera."""
    fwd, right = ned_to_body(n - truth.north_m, e - truth.east_m, truth.yaw_deg)
    return body_to_camera(fwd, right, d - truth.down_m, camera.mount_pitch_down_deg)


def project_target(
    truth: VehicleTruth, target_ne: tuple[float, float], height_m: float, width_m: float, camera: CameraModel
) -> tuple[float, float, float, float] | None:
    """Normalized box (x, y, w, h) of an upright target standing at target_ne, or None when behind the camera."""
    n, e = target_ne
    xf, yf, zf = _to_camera(truth, n, e, 0.0, camera)
    xh, yh, zh = _to_camera(truth, n, e, -height_m, camera)
    if zf < 0.1 or zh < 0.1:
        return None
    uf = 0.5 + camera.fx_px * xf / zf / camera.width_px
    uh = 0.5 + camera.fx_px * xh / zh / camera.width_px
    vf = 0.5 + camera.fy_px * yf / zf / camera.height_px
    vh = 0.5 + camera.fy_px * yh / zh / camera.height_px
    w = camera.fx_px * width_m / (0.5 * (zf + zh)) / camera.width_px
    xc = 0.5 * (uf + uh)
    return (xc - w / 2.0, vh, w, vf - vh)


def vehicle_state(truth: VehicleTruth, params: VehicleParams) -> VehicleState:
    """What the link would report for this truth (home at the origin)."""
    return VehicleState(
        time_s=truth.time_s,
        ned_position_m=(truth.north_m, truth.east_m, truth.down_m),
        ned_velocity_m_s=(truth.vn_m_s, truth.ve_m_s, truth.vd_m_s),
        roll_deg=truth.roll_deg,
        pitch_deg=truth.pitch_deg,
        yaw_deg=truth.yaw_deg,
        relative_alt_m=truth.altitude_m,
        flight_mode=FlightMode.OFFBOARD,
        armed=truth.armed,
        in_air=truth.in_air,
        battery_remaining_frac=truth.battery_frac,
        gps_fix_type=3,
        num_satellites=12,
        home_valid=True,
        home_lat_deg=47.0,
        home_lon_deg=8.0,
        home_alt_m=0.0,
        position_valid=True,
    )


def run_scenario(
    sc: Scenario, config: FollowConfig | None = None, setup: HarnessSetup | None = None
) -> ScenarioResult:
    """Fly one scenario in simulated time and measure it."""
    config = config or FollowConfig()
    setup = setup or HarnessSetup()
    camera, params = setup.camera, setup.vehicle
    dt = 1.0 / setup.control_rate_hz
    sub_dt = dt / setup.vehicle_substeps
    d_m = config.follow_distance_m
    truth = VehicleTruth(armed=True, down_m=-setup.altitude_m, yaw_deg=0.0)

    rng = random.Random(setup.seed)

    def frame(t_capture: float, at: VehicleTruth) -> Observation:
        tn, te = _target_ne(sc, d_m, t_capture)
        if sc.target_depth_m > 0.0:  # the camera sees the near edge, half the depth closer along the line of sight
            dn, de = tn - at.north_m, te - at.east_m
            shift = 0.5 * sc.target_depth_m / max(1e-6, math.hypot(dn, de))
            tn, te = tn - dn * shift, te - de * shift
        box = project_target(at, (tn, te), sc.target_height_m, sc.target_width_m, camera)
        if box is not None and setup.box_noise_frac > 0:
            # jitter the edges (not the size directly), as a tracker's box wobbles
            x0, y0 = box[0] + rng.gauss(0, setup.box_noise_frac), box[1] + rng.gauss(0, setup.box_noise_frac)
            x1 = box[0] + box[2] + rng.gauss(0, setup.box_noise_frac)
            y1 = box[1] + box[3] + rng.gauss(0, setup.box_noise_frac)
            box = (x0, y0, max(1e-4, x1 - x0), max(1e-4, y1 - y0))
        if box is not None and setup.box_settle_frac and t_capture > 0.0:
            box = (box[0], box[1], box[2],
                   box[3] + setup.box_settle_frac * min(1.0, t_capture / max(1e-6, setup.box_settle_s)))
        hidden = sc.kind == "lost" and sc.lost_at_s <= t_capture < sc.lost_at_s + sc.lost_for_s
        if box is None:
            return Observation(box_norm=(0.0, 0.0, 0.0, 0.0), score=0.0, capture_time_s=t_capture, valid=False)
        return Observation(box_norm=box, score=LOST_SCORE if hidden else 0.9, capture_time_s=t_capture)

    state = ctl.engage(ctl.initial_state(config), frame(0.0, truth), vehicle_state(truth, params), 0.0, config)
    history: deque[VehicleState] = deque(maxlen=int(3.0 * setup.control_rate_hz) + 1)
    in_flight: deque[tuple[float, Observation]] = deque()
    frame_period = 1.0 / sc.obs_rate_hz
    next_capture = frame_period
    trace: list[TraceRow] = []
    transitions: list[tuple[float, str, str, str]] = []
    actions: list[tuple[float, str]] = []
    hold_by_link = False
    # commands wait here for setup.command_delay_s: an unmodelled transport delay (not latency-compensated)
    cmd_queue: deque[tuple[float, VelocityBodyCmd | None]] = deque()  # None: the link holds
    applied: VelocityBodyCmd | None = VelocityBodyCmd()
    n_ticks = round(sc.duration_s * setup.control_rate_hz)
    for k in range(n_ticks + 1):
        t = k * dt
        if next_capture <= t + 1e-9:  # a frame is due: captured now, delivered after the latency
            while next_capture <= t + 1e-9:
                next_capture += frame_period
            in_flight.append((t + sc.latency_s, frame(t, truth)))
        obs = None
        while in_flight and in_flight[0][0] <= t + 1e-9:
            obs = in_flight.popleft()[1]  # the newest delivered frame wins, as in the pipeline
        vs = vehicle_state(truth, params)
        history.append(vs)
        yaw_cap = yaw_at(list(history), obs.capture_time_s) if obs is not None else math.nan
        state, cmd, status = ctl.step(state, obs, vs, yaw_cap, camera, config, t)
        transitions.extend((t, a, b, why) for a, b, why in status.transitions)
        if status.requested_action:
            actions.append((t, status.requested_action))
            hold_by_link = True  # the link switches to hold / RTL / land; in the harness the vehicle stops

        tn, te = _target_ne(sc, d_m, t)
        box = project_target(truth, (tn, te), sc.target_height_m, sc.target_width_m, camera)
        xc = box[0] + box[2] / 2.0 if box else math.nan
        fwd, right = ned_to_body(tn - truth.north_m, te - truth.east_m, truth.yaw_deg)
        trace.append(TraceRow(
            time_s=t,
            range_m=math.hypot(tn - truth.north_m, te - truth.east_m),
            center_err_frac=xc - 0.5,
            bearing_deg=math.degrees(math.atan2(right, fwd)),
            cmd=cmd,
            phase=status.phase,
            diagnostics=status.diagnostics,
            outrun=status.outrun,
            vehicle_ne_m=(truth.north_m, truth.east_m),
        ))

        # the autopilot turns the body-frame setpoint into NED with its heading when the setpoint arrives
        cmd_queue.append((t + setup.command_delay_s, None if hold_by_link else cmd))
        while cmd_queue and cmd_queue[0][0] <= t + 1e-9:
            applied = cmd_queue.popleft()[1]
        if applied is None:
            target = VelocityTarget()
        else:
            vn, ve = body_to_ned(applied.forward_m_s, applied.right_m_s, truth.yaw_deg)
            target = VelocityTarget(vn_m_s=vn, ve_m_s=ve, vd_m_s=applied.down_m_s,
                                    yaw_rate_deg_s=applied.yawspeed_deg_s)
        for _ in range(setup.vehicle_substeps):
            truth = vehicle_step(truth, target, params, sub_dt)
        truth = replace(truth, time_s=(k + 1) * dt)  # keep the clock exact (no float drift against ticks)
    metrics = _metrics(sc, config, setup, trace, transitions, actions)
    return ScenarioResult(scenario=sc, metrics=metrics, trace=trace, transitions=transitions,
                          requested_actions=actions)


def sign_changes(values: list[float], eps: float) -> int:
    """Sign flips, ignoring values within +-eps of zero (so a settled zero does not count as chatter)."""
    count, last = 0, 0
    for v in values:
        s = 1 if v > eps else (-1 if v < -eps else 0)
        if s and last and s != last:
            count += 1
        if s:
            last = s
    return count


def _settling(times: list[float], ok: list[bool], start_s: float) -> float:
    """Time from start_s after which ok stays true to the end; inf when it never settles."""
    settled_at = math.inf
    for t, good in zip(times, ok):
        if t < start_s:
            continue
        if good:
            if settled_at == math.inf:
                settled_at = t
        else:
            settled_at = math.inf
    return settled_at - start_s


def _peak_to_peak(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return (max(finite) - min(finite)) if finite else 0.0


def _metrics(
    sc: Scenario, config: FollowConfig, setup: HarnessSetup, trace: list[TraceRow],
    transitions: list[tuple[float, str, str, str]], actions: list[tuple[float, str]],
) -> dict[str, object]:
    limits = config.limits
    d_m = config.follow_distance_m
    times = [r.time_s for r in trace]
    range_frac = [(r.range_m - d_m) / d_m for r in trace]
    center = [r.center_err_frac for r in trace]
    in_band = [abs(rf) <= 0.15 and abs(c) <= 0.10 for rf, c in zip(range_frac, center)]

    ok_limits = all(within_limits(r.cmd, limits) for r in trace)
    dt = 1.0 / setup.control_rate_hz
    tol = 1e-6
    for a, b in pairwise(trace):
        ok_limits = ok_limits and (
            abs(b.cmd.forward_m_s - a.cmd.forward_m_s) <= limits.max_forward_accel_m_s2 * dt + tol
            and abs(b.cmd.right_m_s - a.cmd.right_m_s) <= limits.max_lateral_accel_m_s2 * dt + tol
            and abs(b.cmd.down_m_s - a.cmd.down_m_s) <= limits.max_vertical_accel_m_s2 * dt + tol
            and abs(b.cmd.yawspeed_deg_s - a.cmd.yawspeed_deg_s) <= limits.max_yaw_accel_deg_s2 * dt + tol
        )

    n_sign_changes = sign_changes([r.cmd.yawspeed_deg_s for r in trace], 0.5) + sign_changes(
        [r.cmd.forward_m_s for r in trace], 0.05
    )
    eval_rows = [i for i, t in enumerate(times) if t >= sc.eval_from_s]
    if sc.kind == "lost":
        # Range/centre targets are for following: count only the time before the loss and from 5 s after it
        # ends, and only while FOLLOWING (after the lost action the vehicle stays put).
        back = sc.lost_at_s + sc.lost_for_s
        eval_rows = [i for i in eval_rows if (times[i] < sc.lost_at_s or times[i] >= back + 5.0)
                     and trace[i].phase == ctl.FOLLOWING]
    range_err = max((abs(range_frac[i]) for i in eval_rows), default=math.nan)
    center_err = max((abs(center[i]) for i in eval_rows if math.isfinite(center[i])), default=math.nan)

    if sc.kind == "yaw_step":
        step_deg = sc.step_deg
        settle_band = 0.05 * step_deg
        bearing = [r.bearing_deg for r in trace]
        settling = _settling(times, [abs(b) <= settle_band for b in bearing], sc.step_at_s)
        after = [b for t, b in zip(times, bearing) if t >= sc.step_at_s]
        overshoot = max(0.0, -min(after) / step_deg) if after else math.nan
    else:
        start = sc.lost_at_s + sc.lost_for_s if sc.kind == "lost" else 0.0
        settling = _settling(times, in_band, start)
        overshoot = max(0.0, max(-rf for rf in range_frac))  # how far inside the follow distance it came

    # Growing oscillation: compare the peak-to-peak of the errors late in the run with earlier (both after
    # the approach), for the following phases only.
    follow_rows = [i for i in range(len(trace)) if trace[i].phase == ctl.FOLLOWING and times[i] >= sc.eval_from_s]
    half = len(follow_rows) // 2
    early, late = follow_rows[:half], follow_rows[half:]
    growth = 0.0
    if early and late:
        for series, floor in ((center, 0.01), (range_frac, 0.01)):
            p_early = _peak_to_peak([series[i] for i in early])
            p_late = _peak_to_peak([series[i] for i in late])
            growth = max(growth, (p_late - floor) / max(p_early, floor))
    stable = growth <= 1.5

    phase_seq = [(a, b) for _, a, b, _ in transitions]
    checks: dict[str, bool] = {"within_limits": ok_limits}
    if sc.kind == "yaw_step":
        checks["settles_within_3s"] = settling <= 3.0
        checks["overshoot_below_10pct"] = overshoot < 0.10
        checks["stable"] = stable
    elif sc.kind == "follow":
        checks["range_within_15pct_after_5s"] = range_err <= 0.15
        checks["center_within_10pct_after_5s"] = center_err <= 0.10
        checks["stable"] = stable
    else:
        lost_seq = [(ctl.IDLE, ctl.FOLLOWING), (ctl.FOLLOWING, ctl.COASTING), (ctl.COASTING, ctl.DECAYING),
                    (ctl.DECAYING, ctl.LOST_HOVER)]
        hover_rows = [r for r in trace if r.phase == ctl.LOST_HOVER]
        checks["hover_is_still"] = bool(hover_rows) and all(
            abs(r.cmd.forward_m_s) < 1e-6 and abs(r.cmd.yawspeed_deg_s) < 1e-6 for r in hover_rows
        )
        coast = [t for t, a, b, _ in transitions if b == ctl.COASTING]
        decay = [t for t, a, b, _ in transitions if b == ctl.DECAYING]
        hover = [t for t, a, b, _ in transitions if b == ctl.LOST_HOVER]
        if coast and decay and hover:
            lost_t = sc.lost_at_s + sc.latency_s
            checks["timings"] = (
                lost_t - 0.1 <= coast[0] <= lost_t + config.max_obs_age_s
                and abs(decay[0] - coast[0] - config.lost.coast_s) <= 0.15
                and abs(hover[0] - coast[0] - config.lost.lost_hover_s) <= 0.15
            )
        else:
            checks["timings"] = False
        if sc.lost_for_s > config.lost.lost_action_s:
            expected = lost_seq + [(ctl.LOST_HOVER, ctl.LOST_ACTION)]
            checks["sequence_in_order"] = phase_seq == expected
            checks["action_requested_once"] = [a for _, a in actions] == [config.lost.action]
            checks["stays_stopped"] = trace[-1].phase == ctl.LOST_ACTION and trace[-1].cmd.is_zero()
        else:
            expected = lost_seq + [(ctl.LOST_HOVER, ctl.REACQUIRING), (ctl.REACQUIRING, ctl.FOLLOWING)]
            checks["sequence_in_order"] = phase_seq == expected
            checks["no_action"] = not actions
            checks["follows_again"] = trace[-1].phase == ctl.FOLLOWING and settling <= 8.0
            checks["stable"] = stable

    def num(v: float) -> float | None:
        return round(v, 4) if math.isfinite(v) else None

    return {
        "settling_s": num(settling),
        "overshoot_frac": num(overshoot),
        "range_err_frac": num(range_err),
        "center_err_frac": num(center_err),
        "sign_changes": n_sign_changes,
        "within_limits": ok_limits,
        "stable": stable,
        "oscillation_growth": num(growth),
        "peak_forward_m_s": num(max(r.cmd.forward_m_s for r in trace)),
        "peak_backward_m_s": num(max(-r.cmd.forward_m_s for r in trace)),
        "peak_abs_yawspeed_deg_s": num(max(abs(r.cmd.yawspeed_deg_s) for r in trace)),
        "peak_abs_down_m_s": num(max(abs(r.cmd.down_m_s) for r in trace)),
        "phases": [f"{a}->{b}" for a, b in phase_seq],
        # episodes of "the target outruns the vehicle" the controller reported (ControlStatus.outrun rising edges)
        "outrun_reported": sum(1 for a, b in pairwise(trace) if b.outrun and not a.outrun) + int(trace[0].outrun),
        "requested_actions": [a for _, a in actions],
        "checks": checks,
        "pass": all(checks.values()),
    }


def run_all(
    config: FollowConfig | None = None, names: list[str] | None = None, setup: HarnessSetup | None = None
) -> dict[str, dict[str, object]]:
    """Metrics of each named scenario (all by default)."""
    out: dict[str, dict[str, object]] = {}
    for name in names or list(SCENARIOS):
        out[name] = run_scenario(SCENARIOS[name], config, setup).metrics
    return out


__all__ = [
    "SCENARIOS",
    "HarnessSetup",
    "Scenario",
    "ScenarioResult",
    "TraceRow",
    "project_target",
    "run_all",
    "run_scenario",
    "vehicle_state",
]

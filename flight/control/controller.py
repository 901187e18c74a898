"""The follow controller: target box + vehicle state -> body velocity setpoint and a status saying why.
More in docs/module_notes.md (flight.control.controller).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from flight.control import lead, orbit, outrun
from flight.control.box_range import horizontal_bearing_deg, range_estimate
from flight.control.follow_config import FollowConfig, LostTargetConfig, orbit_problem
from flight.control.history import wrap_deg
from flight.control.pid import PidState, pid_step
from flight.control.safety import apply_safety
from flight.control.types import (
    ZERO_CMD,
    CameraModel,
    FlightError,
    Observation,
    VehicleState,
    VelocityBodyCmd,
)

IDLE = "IDLE"
FOLLOWING = "FOLLOWING"
COASTING = "COASTING"
DECAYING = "DECAYING"
LOST_HOVER = "LOST_HOVER"
REACQUIRING = "REACQUIRING"
LOST_ACTION = "LOST_ACTION"
PHASES = (IDLE, FOLLOWING, COASTING, DECAYING, LOST_HOVER, REACQUIRING, LOST_ACTION)
_LOST_STAGES = (COASTING, DECAYING, LOST_HOVER, LOST_ACTION)  # in the order time passes through them

# engage / re-acquisition: a measured range at most this fraction short of the hold distance glides out to it
# (gains.engage_glide_m_s); a target closer than that is backed off from at once, as always
GLIDE_MAX_SHORTFALL_FRAC = 0.2
# a new track (engage, re-acquisition) carries the tracker's own settling (a box adapting after initialisation
# grows or shrinks for ~1 s) and the target filter's start-up: read as the target coming closer, that backed the
# vehicle off at engage. The backward share of the target's estimated motion (feed-forward and catch-up) is
# therefore left out for BACKWARD_LEAD_WAIT_S and fades in over the next BACKWARD_LEAD_FADE_S, and meanwhile the
# range set-point follows the estimate in within GLIDE_MAX_SHORTFALL_FRAC (_range_setpoint); forward motion is
# followed from the first frame, and a target that closes in by more than that is backed off from at once.
BACKWARD_LEAD_WAIT_S = 1.5
BACKWARD_LEAD_FADE_S = 1.0

Transition = tuple[str, str, str]


class EngageRefused(FlightError, ValueError):
    """engage() cannot lock on: the message says what is missing (a usable box, the vehicle's altitude)."""


@dataclass(frozen=True)
class ControllerState:
    """Everything the controller remembers between steps; an immutable value."""

    phase: str = IDLE
    lost_stage: str = ""  # COASTING..LOST_ACTION while the target is lost (phase may say REACQUIRING)
    ref_box_h_norm: float = math.nan  # box height (fraction of image height) that means "at follow distance"
    ref_alt_m: float = math.nan  # relative altitude to hold (already inside floor/ceiling)
    ref_center_norm: tuple[float, float] = (0.5, 0.5)  # box centre at lock-on (image geometry of ref_box_h_norm)
    yaw_pid: PidState = field(default_factory=PidState)
    distance_pid: PidState = field(default_factory=PidState)
    altitude_pid: PidState = field(default_factory=PidState)
    lateral_pid: PidState = field(default_factory=PidState)  # orbit: tangential speed correction (flight.control.orbit)
    last_time_s: float = math.nan  # now_s of the previous step (or engage)
    cmd: VelocityBodyCmd = ZERO_CMD  # the last command that left the safety envelope
    held_cmd: VelocityBodyCmd = ZERO_CMD  # the last command computed while FOLLOWING (coasting holds it)
    last_good_capture_s: float = math.nan  # capture time of the last frame that showed the target
    last_bearing_deg: float = math.nan  # that frame's bearing, referred to `last_ref_yaw_deg`
    last_ref_yaw_deg: float = math.nan  # vehicle heading the bearing is relative to
    last_range_m: float = math.nan  # that frame's range estimate (NaN: none)
    last_size_ratio: float = math.nan  # that frame's box height / reference height
    los_deg: float = math.nan  # world direction (heading + bearing) to the target at the last frame's capture
    los_rate_deg_s: float = math.nan  # low-passed rate of los_deg (the target's motion seen from the vehicle)
    target_ne_m: tuple[float, float] = (math.nan, math.nan)  # filtered ground position of the target (NED)
    target_vel_ne_m_s: tuple[float, float] = (math.nan, math.nan)  # its filtered ground velocity
    target_rejects: int = 0  # consecutive target fixes rejected as box jumps
    glide_pending: bool = False  # engaged / re-acquired: the next range estimate may start a set-point glide
    track_start_s: float = math.nan  # capture time of the frame the current track (engage, re-acquisition) began
    range_setpoint_m: float = math.nan  # the gliding range set-point (NaN: the hold distance itself)
    outrun_since_s: float = math.nan  # when the range last started to run away at full forward command (NaN: not)
    outrun_range_m: float = math.nan  # the range then
    outrun: bool = False  # an outrun episode is under way (reported once, at its start)
    good_frames: int = 0  # consecutive frames above the threshold while lost
    requested_action: str | None = None  # the lost action once requested (LOST_ACTION)
    pending: tuple[Transition, ...] = ()  # transitions made outside step() (engage), reported by the next step


@dataclass(frozen=True)
class ControlStatus:
    """Why the command is what it is."""

    phase: str
    reason: str
    requested_action: str | None = None  # "hold" | "rtl" | "land" on the one step that requests it
    diagnostics: dict[str, float] = field(default_factory=dict)
    transitions: tuple[Transition, ...] = ()
    limited: tuple[str, ...] = ()  # names of the safety limits that changed the command
    outrun: bool = False  # the target outruns the vehicle (flight.control.outrun): True from an episode's start to its end

    @property
    def lost(self) -> bool:
        return self.phase in (LOST_HOVER, LOST_ACTION)


def initial_state(config: FollowConfig) -> ControllerState:
    """The state before any lock-on: IDLE, zero command."""
    del config  # the same for every config today; kept in the signature so it can depend on it
    return ControllerState()


def _finite(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _box_problem(obs: Observation | None) -> str:
    """Why this observation's box cannot be used, or "" when it can."""
    if obs is None:
        return "no observation"
    try:
        x, y, w, h = obs.box_norm
    except (TypeError, ValueError):
        return f"malformed box {obs.box_norm!r}"
    if not all(_finite(v) for v in (x, y, w, h)):
        return "non-finite box"
    if not (w > 0.0 and h > 0.0):
        return f"empty box (w={w:.3g}, h={h:.3g})"
    if not all(math.isfinite(v) for v in (x + w / 2.0, y + h)):
        return "non-finite box"
    if not (-0.5 <= x + w / 2.0 <= 1.5 and -0.5 <= y + h <= 2.0):
        return "box far outside the image"
    return ""


def _frame_problem(obs: Observation, config: FollowConfig) -> str:
    """Why this frame does not count as 'target seen', or "" when it does."""
    if not obs.valid:
        return "tracker reported a failed frame"
    if not _finite(obs.score):
        return "non-finite score"
    if obs.score < config.score_threshold:
        return f"score {obs.score:.2f} below threshold {config.score_threshold:.2f}"
    if not _finite(obs.capture_time_s):
        return "frame without a capture time"
    return _box_problem(obs)


def engage(
    state: ControllerState, obs: Observation, vehicle: VehicleState, now_s: float, config: FollowConfig
) -> ControllerState:
    """Lock on to the target in `obs`: take the reference box height and altitude, reset the PIDs, FOLLOWING.

    Raises EngageRefused when the box is unusable, or when the altitude to hold is unknown (no `altitude_m` in
    the config and no finite `vehicle.relative_alt_m`).
    """
    problem = _box_problem(obs) or orbit_problem(config)
    if problem:
        raise EngageRefused(f"cannot lock on: {problem}")
    ref_h = config.target_height_ratio if config.target_height_ratio is not None else float(obs.box_norm[3])
    alt = config.altitude_m if config.altitude_m is not None else vehicle.relative_alt_m
    if not _finite(alt):
        raise EngageRefused("cannot lock on: vehicle altitude unknown (no telemetry yet and no altitude_m configured)")
    ref_alt = config.limits.clamp_altitude(float(alt))
    capture = obs.capture_time_s if _finite(obs.capture_time_s) else now_s
    reason = (
        f"engaged ({config.mode}, {config.distance_mode}): reference box height {ref_h:.3f}, hold altitude {ref_alt:.1f} m"
    )
    return ControllerState(
        phase=FOLLOWING,
        ref_box_h_norm=ref_h,
        ref_center_norm=(
            (float(obs.box_norm[0] + obs.box_norm[2] / 2.0), float(obs.box_norm[1] + obs.box_norm[3] / 2.0))
            if config.target_height_ratio is None else (0.5, 0.5)
        ),
        ref_alt_m=ref_alt,
        last_time_s=now_s if _finite(now_s) else math.nan,
        cmd=state.cmd,  # the slew limiter continues from what the vehicle was last told
        last_good_capture_s=capture if _finite(capture) else math.nan,
        glide_pending=True,
        track_start_s=capture if _finite(capture) else math.nan,
        pending=state.pending + ((state.phase, FOLLOWING, reason),),
    )


def disengage(state: ControllerState, reason: str = "disengaged") -> ControllerState:
    """Stop following: IDLE, zero command from the next step on (the link does the hold)."""
    if state.phase == IDLE:
        return state
    return replace(
        ControllerState(cmd=state.cmd, last_time_s=state.last_time_s),
        pending=state.pending + ((state.phase, IDLE, reason),),
    )


def hovered(state: ControllerState, now_s: float) -> ControllerState:
    """The vehicle was told zero velocity outside step() (the app's video-stall hover, or the link's safe stop before
    a hold it engages from): the slew limiter continues from zero, so following on afterwards ramps up instead of
    jumping back to the command from before."""
    return replace(state, cmd=ZERO_CMD, last_time_s=now_s if _finite(now_s) else state.last_time_s)


def estimates(state: ControllerState) -> dict[str, float | list[float] | None]:
    """The controller's own view of the target, for logs and status panels: its range estimate (m) and the
    target's estimated ground velocity (NED m/s) and speed; None where it has none (not following, no fix yet)."""
    vn, ve = state.target_vel_ne_m_s
    known = state.phase != IDLE and _finite(vn) and _finite(ve)
    return {
        "range_est_m": float(state.last_range_m) if state.phase != IDLE and _finite(state.last_range_m) else None,
        "target_vel_ne_m_s": [float(vn), float(ve)] if known else None,
        "target_speed_m_s": math.hypot(vn, ve) if known else None,
    }


def _dead_band(error: float, band: float) -> float:
    if abs(error) <= band:
        return 0.0
    return error - math.copysign(band, error)


def _stage_for(lost_for_s: float, lost: LostTargetConfig) -> str:
    if lost_for_s > lost.lost_action_s:
        return LOST_ACTION
    if lost_for_s > lost.lost_hover_s:
        return LOST_HOVER
    if lost_for_s > lost.coast_s:
        return DECAYING
    return COASTING


def _stage_reason(stage: str, config: FollowConfig) -> str:
    lost = config.lost
    if stage == DECAYING:
        return f"target not seen for more than coast_s={lost.coast_s:g} s; command decaying to zero"
    if stage == LOST_HOVER:
        return f"target not seen for more than lost_hover_s={lost.lost_hover_s:g} s; hovering, target LOST"
    if stage == LOST_ACTION:
        return f"target not seen for more than lost_action_s={lost.lost_action_s:g} s; requesting {lost.action}"
    return "target not seen"


def _altitude_hold(
    state: ControllerState, vehicle: VehicleState, config: FollowConfig, dt_s: float
) -> tuple[PidState, float, float]:
    """(pid state, down_m_s, altitude error m): hold ref_alt_m."""
    alt = vehicle.relative_alt_m
    if not (_finite(alt) and _finite(state.ref_alt_m)):
        return state.altitude_pid, 0.0, math.nan
    limits = config.limits
    pid, up = pid_step(
        state.altitude_pid, config.gains.altitude, state.ref_alt_m, alt, dt_s, -limits.max_down_m_s, limits.max_up_m_s
    )[:2]
    return pid, -up, state.ref_alt_m - alt


def _backward_lead_weight(state: ControllerState, now_s: float) -> float:
    """0 .. 1: how much of the target's estimated motion towards us may lead the forward command yet
    (BACKWARD_LEAD_*); 1 when the track's start is unknown."""
    if not (_finite(state.track_start_s) and _finite(now_s)):
        return 1.0
    age_s = now_s - state.track_start_s
    return min(1.0, max(0.0, (age_s - BACKWARD_LEAD_WAIT_S) / BACKWARD_LEAD_FADE_S))


def _range_setpoint(
    setpoint_m: float, glide_pending: bool, range_m: float, hold_m: float, config: FollowConfig, dt_s: float,
    settling: bool = False,
) -> float:
    """The range the distance loop aims at: the hold distance, or while a glide lasts a set-point that started at
    the range measured at engage (a shortfall of at most GLIDE_MAX_SHORTFALL_FRAC) and moves out at
    gains.engage_glide_m_s. The operator engaged on a framing they judged right; an estimate a little short of the
    hold distance (ground_range sees the target's near edge, a tracker's box bottom sits low) is let out gently
    instead of being closed at once with a backward jolt. While a new track settles (`settling`, the first
    BACKWARD_LEAD_WAIT_S + BACKWARD_LEAD_FADE_S) the set-point also follows the estimate in, within the same
    shortfall: a tracker's box that grows after lock-on reads as the target closing in, and a target that really
    comes closer than that is backed off from at once. NaN: no glide (the hold distance)."""
    rate = config.gains.engage_glide_m_s
    in_band = rate > 0.0 and hold_m * (1.0 - GLIDE_MAX_SHORTFALL_FRAC) <= range_m < hold_m
    if glide_pending:
        return range_m if in_band else math.nan
    if _finite(setpoint_m):
        setpoint_m += rate * max(0.0, dt_s)
    if settling and in_band:
        setpoint_m = min(setpoint_m, range_m) if _finite(setpoint_m) else range_m
    if not _finite(setpoint_m):
        return math.nan
    return setpoint_m if setpoint_m < hold_m else math.nan


def _outrun_step(state: ControllerState, cmd: VelocityBodyCmd, vehicle: VehicleState, config: FollowConfig,
                 now_s: float) -> ControllerState:
    """Advance the outrun episode (flight.control.outrun) with this step's range, command and speeds."""
    following = (state.phase == FOLLOWING and config.distance_mode != "yaw_only" and _finite(state.last_range_m)
                 and _finite(now_s))
    episode = outrun.step(
        outrun.Episode(state.outrun, state.outrun_since_s, state.outrun_range_m), following=following,
        range_m=state.last_range_m, hold_m=config.hold_distance_m, forward_m_s=cmd.forward_m_s,
        max_forward_m_s=config.limits.max_forward_m_s,
        target_m_s=lead.target_los_speed_m_s(state.target_vel_ne_m_s, state.los_deg),
        own_m_s=lead.own_forward_m_s(vehicle), now_s=now_s)
    return replace(state, outrun=episode.active, outrun_since_s=episode.since_s, outrun_range_m=episode.range_m)


def _follow_command(
    state: ControllerState, vehicle: VehicleState, config: FollowConfig, dt_s: float, now_s: float,
    diag: dict[str, float],
) -> tuple[ControllerState, VelocityBodyCmd]:
    """Run the yaw and distance PIDs on the latest bearing and range (new frame or propagated)."""
    limits = config.limits
    bearing = state.last_bearing_deg
    if config.latency_compensation and _finite(state.last_ref_yaw_deg) and _finite(vehicle.yaw_deg):
        # What the frame saw, minus what we have turned since it was captured, plus how far the target's line
        # of sight has moved meanwhile (its estimated rate times the frame's age).
        turned = wrap_deg(vehicle.yaw_deg - state.last_ref_yaw_deg)
        bearing = bearing - turned
        age_s = now_s - state.last_good_capture_s if _finite(now_s) and _finite(state.last_good_capture_s) else 0.0
        age_s = min(config.max_obs_age_s, max(0.0, age_s))
        if _finite(state.los_rate_deg_s):
            bearing += state.los_rate_deg_s * age_s
        diag["yaw_compensation_deg"] = bearing - state.last_bearing_deg
    diag["bearing_err_deg"] = bearing
    yaw_pid, distance_pid = state.yaw_pid, state.distance_pid
    gains = config.gains
    yawspeed = 0.0
    if _finite(bearing):
        # Feed-forward: turn with the target's line of sight; the PID only removes the remaining error.
        yaw_ff = orbit.yaw_feedforward_deg_s(config, state.los_rate_deg_s)
        diag["yaw_ff_deg_s"] = yaw_ff
        # The PID's process variable is the camera axis' angle from the target (-bearing), set point 0.
        yaw_pid, yaw_fb, _ = pid_step(
            yaw_pid, gains.yaw, 0.0, -bearing, dt_s, -limits.max_yaw_rate_deg_s - yaw_ff,
            limits.max_yaw_rate_deg_s - yaw_ff, error=_dead_band(bearing, config.bearing_dead_band_deg),
        )
        yawspeed = yaw_ff + yaw_fb
    forward = 0.0
    range_m = state.last_range_m
    setpoint_m = state.range_setpoint_m
    glide_pending = state.glide_pending
    if config.distance_mode != "yaw_only" and _finite(range_m):
        hold_m = config.hold_distance_m  # follow_distance_m, or orbit.radius_m
        setpoint_m = _range_setpoint(setpoint_m, glide_pending, range_m, hold_m, config, dt_s,
                                     settling=_backward_lead_weight(state, now_s) < 1.0)
        glide_pending = False
        error_m = range_m - (setpoint_m if _finite(setpoint_m) else hold_m)
        diag["range_err_m"] = range_m - hold_m
        if _finite(setpoint_m):
            diag["range_setpoint_m"] = setpoint_m
        band_m = config.range_dead_band_frac * hold_m
        # Feed-forward: the target's speed along the line of sight, from its filtered ground track (flight.control.lead).
        los_now = vehicle.yaw_deg + bearing if _finite(bearing) else vehicle.yaw_deg
        settled = _backward_lead_weight(state, now_s)
        fwd_ff = lead.forward_feedforward_m_s(config, state.target_vel_ne_m_s, los_now)
        fwd_ff *= settled if fwd_ff < 0.0 else 1.0
        diag["forward_ff_m_s"] = fwd_ff
        # Process variable -range (closeness), set point -follow distance: farther -> positive forward.
        distance_pid, forward_fb, _ = pid_step(
            distance_pid, orbit.distance_gains(config), -hold_m, -range_m, dt_s,
            -limits.max_backward_m_s - fwd_ff, limits.max_forward_m_s - fwd_ff, error=_dead_band(error_m, band_m),
        )
        target_los = lead.target_los_speed_m_s(state.target_vel_ne_m_s, los_now)
        target_los *= settled if target_los < 0.0 else 1.0
        if config.mode == "orbit":
            # circling, the vehicle's velocity loop lags every radial correction against its own turning
            # setpoint (PX4 drifts outwards): all of the wanted speed is the catch-up's to make up, as before
            target_los = fwd_ff + forward_fb
        catch_up = lead.catch_up_m_s(config, fwd_ff + forward_fb, target_los, vehicle)  # it lags: ask for more
        diag["forward_catch_up_m_s"] = catch_up
        forward = fwd_ff + forward_fb + catch_up
        if _finite(bearing):
            # Flying forward while the target is far to the side mostly moves across its line of sight.
            forward *= max(0.0, math.cos(math.radians(min(90.0, abs(bearing)))))
    altitude_pid, down, alt_err = _altitude_hold(state, vehicle, config, dt_s)
    diag["altitude_err_m"] = alt_err
    lateral_pid, right = orbit.lateral_step(config, state.lateral_pid, state.target_vel_ne_m_s, vehicle, dt_s)
    cmd = VelocityBodyCmd(forward_m_s=forward, right_m_s=right, down_m_s=down, yawspeed_deg_s=yawspeed)
    return replace(state, yaw_pid=yaw_pid, distance_pid=distance_pid, altitude_pid=altitude_pid,
                   lateral_pid=lateral_pid, held_cmd=cmd, glide_pending=glide_pending,
                   range_setpoint_m=setpoint_m), cmd


def _lost_command(
    state: ControllerState, vehicle: VehicleState, config: FollowConfig, dt_s: float, lost_for_s: float,
    diag: dict[str, float],
) -> tuple[ControllerState, VelocityBodyCmd]:
    """Held, decaying or zero horizontal/yaw command by lost stage; altitude hold continues."""
    stage = state.lost_stage
    lost = config.lost
    held = state.held_cmd
    if stage == COASTING:
        scale = 1.0
    elif stage == DECAYING and _finite(lost_for_s) and lost.lost_hover_s > lost.coast_s:
        scale = min(1.0, max(0.0, (lost.lost_hover_s - lost_for_s) / (lost.lost_hover_s - lost.coast_s)))
    else:
        scale = 0.0
    diag["decay_scale"] = scale
    altitude_pid, down, alt_err = _altitude_hold(state, vehicle, config, dt_s)
    diag["altitude_err_m"] = alt_err
    cmd = VelocityBodyCmd(
        forward_m_s=held.forward_m_s * scale,
        right_m_s=held.right_m_s * scale,
        down_m_s=down,
        yawspeed_deg_s=held.yawspeed_deg_s * scale,
    )
    return replace(state, altitude_pid=altitude_pid), cmd


def _filtered_rate(
    prev_rate: float, prev_value: float, value: float, dt_s: float, tau_s: float, max_abs: float, angle: bool
) -> float:
    """Low-passed frame-to-frame rate; a sample above max_abs (a box jump, a re-detection) is ignored."""
    if not (_finite(prev_value) and _finite(value) and dt_s > 0.0):
        return prev_rate
    delta = wrap_deg(value - prev_value) if angle else value - prev_value
    sample = delta / dt_s
    if not math.isfinite(sample) or abs(sample) > max_abs:
        return prev_rate
    if not _finite(prev_rate):
        prev_rate = 0.0  # start from "not moving" rather than from one noisy difference
    alpha = dt_s / (tau_s + dt_s)
    return prev_rate + alpha * (sample - prev_rate)


def _take_frame(
    state: ControllerState, obs: Observation, vehicle: VehicleState, yaw_at_capture_deg: float,
    camera: CameraModel, config: FollowConfig,
) -> ControllerState:
    """Store a good frame's bearing (relative to the heading at capture) and range; update the LOS-rate estimate
    and the target's ground track."""
    x, y, w, h = obs.box_norm
    bearing = horizontal_bearing_deg(camera, x + w / 2.0, y + h / 2.0)
    if config.latency_compensation and _finite(yaw_at_capture_deg):
        ref_yaw = yaw_at_capture_deg
    else:
        ref_yaw = vehicle.yaw_deg if _finite(vehicle.yaw_deg) else math.nan
    prev_range_m = state.last_range_m
    range_m, size_ratio = range_estimate(obs, vehicle, camera, config, state.ref_box_h_norm, state.ref_center_norm)
    los = (ref_yaw + bearing) % 360.0 if _finite(ref_yaw) else math.nan
    dt_frames = obs.capture_time_s - state.last_good_capture_s if _finite(state.last_good_capture_s) else 0.0
    g = config.gains
    state = replace(
        state,
        last_good_capture_s=obs.capture_time_s,
        last_bearing_deg=bearing,
        last_ref_yaw_deg=ref_yaw,
        last_range_m=range_m,
        last_size_ratio=size_ratio,
        los_deg=los,
        los_rate_deg_s=_filtered_rate(state.los_rate_deg_s, state.los_deg, los, dt_frames, g.rate_filter_tau_s,
                                      g.max_los_rate_deg_s, angle=True),
    )
    on, oe, _ = vehicle.ned_position_m
    if all(_finite(v) for v in (on, oe, los, range_m)):
        fix = (on + range_m * math.cos(math.radians(los)), oe + range_m * math.sin(math.radians(los)))
        if all(math.isfinite(v) for v in fix):
            track = lead.track_target((state.target_ne_m, state.target_vel_ne_m_s, state.target_rejects), fix,
                                      dt_frames, prev_range_m if _finite(prev_range_m) else range_m, g)
            state = replace(state, target_ne_m=track[0], target_vel_ne_m_s=track[1], target_rejects=track[2])
    return state


def _reset_pids(state: ControllerState) -> ControllerState:
    """Fresh PIDs and rate estimators (re-acquisition: the old target motion is stale)."""
    return replace(
        state, yaw_pid=PidState(), distance_pid=PidState(), altitude_pid=PidState(), lateral_pid=PidState(), los_deg=math.nan,
        los_rate_deg_s=math.nan, last_range_m=math.nan, target_ne_m=(math.nan, math.nan),
        target_vel_ne_m_s=(math.nan, math.nan), target_rejects=0, glide_pending=True, range_setpoint_m=math.nan,
    )


def step(
    state: ControllerState,
    obs: Observation | None,
    vehicle: VehicleState,
    yaw_at_capture_deg: float,
    camera: CameraModel,
    config: FollowConfig,
    now_s: float,
) -> tuple[ControllerState, VelocityBodyCmd, ControlStatus]:
    """One control tick. See the module docstring for the contract."""
    transitions: list[Transition] = list(state.pending)
    state = replace(state, pending=())
    dt_raw = now_s - state.last_time_s if (_finite(now_s) and _finite(state.last_time_s)) else 0.0
    dt_raw = max(0.0, dt_raw)
    dt = min(dt_raw, config.max_dt_s)
    diag: dict[str, float] = {}
    reason = ""
    requested: str | None = None

    frame_problem = ""
    if obs is not None:
        frame_problem = _frame_problem(obs, config)
        if not frame_problem and _finite(state.last_good_capture_s) and obs.capture_time_s < state.last_good_capture_s:
            obs, frame_problem = None, ""  # an older frame than one already used: ignore it
    good = obs is not None and not frame_problem
    bad = obs is not None and bool(frame_problem)
    if obs is not None and _finite(obs.score):
        diag["score"] = float(obs.score)

    phase = state.phase
    if phase == IDLE:
        raw, reason = ZERO_CMD, "not engaged"
    elif phase == LOST_ACTION:
        raw, reason = ZERO_CMD, f"lost action {config.lost.action} requested; engage again to follow"
    else:
        if phase == FOLLOWING:
            if good:
                state = _take_frame(state, obs, vehicle, yaw_at_capture_deg, camera, config)
            else:
                age = now_s - state.last_good_capture_s if _finite(now_s) and _finite(state.last_good_capture_s) else 0.0
                if bad:
                    why = frame_problem
                elif age > config.max_obs_age_s:
                    why = f"no frame showing the target for {age:.2f} s (max_obs_age_s={config.max_obs_age_s:g})"
                else:
                    why = ""
                if why:
                    state = replace(state, phase=COASTING, lost_stage=COASTING, good_frames=0)
                    transitions.append((FOLLOWING, COASTING, f"{why}; holding the last command"))
                    reason = why
        else:  # one of the lost phases
            if good:
                count = state.good_frames + 1
                if count >= config.reacquire_frames:
                    msg = (f"re-acquired: {count} consecutive frames above score {config.score_threshold:.2f}; "
                           f"PIDs reset")
                    transitions.append((state.phase, FOLLOWING, msg))
                    state = _reset_pids(replace(state, phase=FOLLOWING, lost_stage="", good_frames=0,
                                                track_start_s=obs.capture_time_s))
                    state = _take_frame(state, obs, vehicle, yaw_at_capture_deg, camera, config)
                    reason = msg
                else:
                    if state.phase != REACQUIRING:
                        seen = f"target seen again (score {obs.score:.2f}); {count}/{config.reacquire_frames} frames"
                        transitions.append((state.phase, REACQUIRING, seen))
                    state = replace(state, phase=REACQUIRING, good_frames=count)
            elif bad:
                if state.phase == REACQUIRING:
                    transitions.append((REACQUIRING, state.lost_stage, f"re-acquisition interrupted: {frame_problem}"))
                state = replace(state, phase=state.lost_stage, good_frames=0)
                reason = frame_problem

        if state.phase == FOLLOWING:
            state, raw = _follow_command(state, vehicle, config, dt, now_s, diag)
            reason = reason or "following"
        else:
            lost_for = now_s - state.last_good_capture_s if _finite(now_s) and _finite(state.last_good_capture_s) else math.nan
            diag["lost_for_s"] = lost_for
            old_stage = state.lost_stage
            new_stage = _stage_for(lost_for, config.lost) if _finite(lost_for) else old_stage
            old_i, new_i = _LOST_STAGES.index(old_stage), _LOST_STAGES.index(new_stage)
            if new_i > old_i:  # time only moves forward through the stages, one transition each
                for i in range(old_i + 1, new_i + 1):
                    stage = _LOST_STAGES[i]
                    if state.phase != REACQUIRING or stage == LOST_ACTION:
                        transitions.append((state.phase, stage, _stage_reason(stage, config)))
                        state = replace(state, phase=stage)
                    state = replace(state, lost_stage=stage)
            if state.lost_stage == LOST_ACTION:
                state = replace(state, phase=LOST_ACTION, good_frames=0, requested_action=config.lost.action)
                requested = config.lost.action
                raw, reason = ZERO_CMD, _stage_reason(LOST_ACTION, config)
            else:
                state, raw = _lost_command(state, vehicle, config, dt, lost_for, diag)
                reason = reason or (
                    f"re-acquiring: {state.good_frames}/{config.reacquire_frames} frames"
                    if state.phase == REACQUIRING else _stage_reason(state.lost_stage, config)
                )

    safe = apply_safety(raw, state.cmd, vehicle, config.limits, dt_raw)
    for key, value in (("range_m", state.last_range_m), ("size_ratio", state.last_size_ratio)):
        if _finite(value):
            diag[key] = value
    if state.phase not in (IDLE, LOST_ACTION):
        diag["good_frames"] = float(state.good_frames)
    diag = {k: float(v) for k, v in diag.items() if _finite(v)}
    state = replace(state, cmd=safe.cmd, last_time_s=now_s if _finite(now_s) else state.last_time_s)
    state = _outrun_step(state, safe.cmd, vehicle, config, now_s)
    status = ControlStatus(
        phase=state.phase,
        reason=reason,
        requested_action=requested,
        diagnostics=diag,
        transitions=tuple(transitions),
        limited=safe.limited,
        outrun=state.outrun,
    )
    return state, safe.cmd, status


__all__ = [
    "COASTING", "DECAYING", "FOLLOWING", "IDLE", "LOST_ACTION", "LOST_HOVER", "PHASES", "REACQUIRING", "ControlStatus",
    "ControllerState", "EngageRefused", "disengage", "engage", "estimates", "initial_state", "step",
]

"""Configuration of the follow controller: frozen dataclasses validated on construction, strict dict round trip.

Every error is a `flight.control.types.ConfigError` naming the dotted key, the value and what is allowed.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from typing import Any

from flight.control.checks import check_choice, check_range, merge
from flight.control.pid import PidGains
from flight.control.safety import SafetyLimits
from flight.control.types import ConfigError

DISTANCE_MODES = ("box_height", "ground_range", "yaw_only")
LOST_ACTIONS = ("hold", "rtl", "land")
REACQUIRE_POLICIES = ("auto", "confirm", "off")  # lost.reacquire: what the app does with a re-acquisition proposal
FOLLOW_MODES = ("follow", "orbit")


def _default_yaw_gains() -> PidGains:
    # deg/s of yaw rate per degree of bearing error; tuned in flight/sim/harness.py on the vehicles fitted to real PX4
    # and ArduCopter (docs/controller.md): kp 2.2 / ki 0.05 left ArduCopter (60 deg/s cap, 22 % yaw overshoot)
    # 80 ms of delay margin; ki 0.05 also wound up during a 30 deg step and held the bearing off by 1.5-2 deg.
    return PidGains(kp=1.6, ki=0.02, kd=0.12, d_filter_tau_s=0.1, i_limit=5.0)


def _default_distance_gains() -> PidGains:
    # m/s of forward speed per metre of range error.
    return PidGains(kp=0.9, ki=0.0, kd=0.0, d_filter_tau_s=0.25, i_limit=2.0)


def _default_altitude_gains() -> PidGains:
    # m/s of climb per metre of altitude error.
    return PidGains(kp=0.8, ki=0.05, kd=0.0, d_filter_tau_s=0.1, i_limit=0.5)


@dataclass(frozen=True)
class FollowGains:
    """The three PID loops (bearing -> yaw rate, range -> forward speed, altitude -> climb rate) and the
    feed-forward of the target's own motion, estimated frame to frame, that lets the PIDs work on small errors."""

    yaw: PidGains = field(default_factory=_default_yaw_gains)  # bearing error (deg) -> yawspeed_deg_s
    distance: PidGains = field(default_factory=_default_distance_gains)  # range error (m) -> forward_m_s
    altitude: PidGains = field(default_factory=_default_altitude_gains)  # altitude error (m) -> climb m/s
    yaw_feedforward: float = 1.0  # fraction of the target's estimated line-of-sight rate added to yawspeed
    distance_feedforward: float = 1.0  # fraction of the target's estimated speed along the line of sight
    catch_up_gain: float = 2.0  # forward m/s added per m/s the vehicle (telemetry) flies short of the wanted
    #                             forward speed, as far as the target's own speed explains it (flight.control.lead);
    #                             never brakes
    engage_glide_m_s: float = 0.25  # engage / re-acquisition inside the hold distance: the range set-point starts
    #                                 at the measured range and moves out at this speed (no backward jolt); 0 = off
    rate_filter_tau_s: float = 0.3  # low-pass time constant of the line-of-sight rate estimate (per frame)
    max_los_rate_deg_s: float = 60.0  # frame-to-frame line-of-sight rates above this are box jumps: ignored
    target_filter_tau_s: float = 0.1  # alpha-beta filter of the target's ground position (distance feed-forward)
    target_jump_m: float = 3.0  # a target fix farther than max(this, 20 % of the range) from the prediction is
    #                             a box jump: ignored (three in a row restart the filter there)

    def __post_init__(self) -> None:
        self.validate("gains")

    def validate(self, prefix: str) -> None:
        for name in ("yaw", "distance", "altitude"):
            gains = getattr(self, name)
            if not isinstance(gains, PidGains):
                raise ConfigError(f"{prefix}.{name}={gains!r} is not a PID gain set; allowed a PidGains mapping")
            gains.validate(f"{prefix}.{name}")
        check_range(f"{prefix}.yaw_feedforward", self.yaw_feedforward, 0.0, 1.5)
        check_range(f"{prefix}.distance_feedforward", self.distance_feedforward, 0.0, 1.5)
        check_range(f"{prefix}.catch_up_gain", self.catch_up_gain, 0.0, 5.0)
        check_range(f"{prefix}.engage_glide_m_s", self.engage_glide_m_s, 0.0, 10.0)
        check_range(f"{prefix}.rate_filter_tau_s", self.rate_filter_tau_s, 0.0, 10.0)
        check_range(f"{prefix}.max_los_rate_deg_s", self.max_los_rate_deg_s, 1.0, 1000.0)
        check_range(f"{prefix}.target_filter_tau_s", self.target_filter_tau_s, 0.01, 10.0)
        check_range(f"{prefix}.target_jump_m", self.target_jump_m, 0.1, 1000.0)


@dataclass(frozen=True)
class LostTargetConfig:
    """What happens while the target is not seen: hold the command, let it decay, hover, then act."""

    coast_s: float = 0.5  # up to this long, keep the last follow command (short occlusions)
    lost_hover_s: float = 1.5  # from coast_s to this, the command decays linearly to zero; then hover, LOST
    lost_action_s: float = 10.0  # beyond this, `action` is requested from the link once
    action: str = "hold"  # hold | rtl | land
    # a re-acquisition proposal (app/pipeline/reacquire.py): auto = take it, confirm = ask the operator, off = log only
    reacquire: str = "confirm"

    def __post_init__(self) -> None:
        self.validate("lost")

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.coast_s", self.coast_s, 0.0, 60.0)
        check_range(f"{prefix}.lost_hover_s", self.lost_hover_s, self.coast_s, 600.0)
        check_range(f"{prefix}.lost_action_s", self.lost_action_s, self.lost_hover_s, 3600.0)
        check_choice(f"{prefix}.action", self.action, LOST_ACTIONS)
        check_choice(f"{prefix}.reacquire", self.reacquire, REACQUIRE_POLICIES)


@dataclass(frozen=True)
class OrbitConfig:
    """mode orbit: circle the target at `radius_m` (the range the distance loop holds) with `rate_deg_s` of
    angular speed around it (signed: + clockwise seen from above), yawing with it to keep the target centred."""

    radius_m: float = 15.0  # ground range to hold while circling (box_height: on the lock-on scale)
    rate_deg_s: float = 10.0  # angular speed around the target; + clockwise seen from above, - anticlockwise
    target_feedforward: float = 1.0  # fraction of the target's estimated speed across the line of sight added
    #                                  to right_m_s (a moving target: the circle moves with it)
    radius_ki: float = 0.15  # integral gain of the distance loop while orbiting (m/s per m.s of radius error):
    #                          a velocity loop that lags a turning setpoint (PX4: integrator in NED, drag) drifts
    #                          outwards, which a proportional loop alone leaves as a standing radius error
    speed_ki: float = 0.3  # integral gain on the tangential speed error from telemetry (1/s): drag keeps PX4's
    #                        velocity loop ~20 % short of a lateral setpoint, which would orbit slower than rate_deg_s
    speed_i_limit_m_s: float = 1.0  # cap of that correction (the sum always stays within max_lateral_m_s)

    def __post_init__(self) -> None:
        self.validate("orbit")

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.radius_m", self.radius_m, 2.0, 500.0)
        check_range(f"{prefix}.rate_deg_s", self.rate_deg_s, -90.0, 90.0)
        check_range(f"{prefix}.target_feedforward", self.target_feedforward, 0.0, 1.5)
        check_range(f"{prefix}.radius_ki", self.radius_ki, 0.0, 2.0)
        check_range(f"{prefix}.speed_ki", self.speed_ki, 0.0, 10.0)
        check_range(f"{prefix}.speed_i_limit_m_s", self.speed_i_limit_m_s, 0.0, 10.0)

    @property
    def right_m_s(self) -> float:
        """The tangential (body right) speed of the circle: v = w R, flown to the left for a clockwise orbit
        (the vehicle faces the target, so its left is the clockwise direction around it)."""
        return -math.radians(self.rate_deg_s) * self.radius_m


def orbit_problem(config: FollowConfig) -> str:
    """Why `config` cannot orbit (key, value, allowed), or "" when it can (or its mode is not orbit)."""
    if config.mode != "orbit":
        return ""
    orbit, limits = config.orbit, config.limits
    if config.distance_mode == "yaw_only":
        return ("mode='orbit' needs a range to hold: distance_mode='yaw_only' is not allowed; allowed one of "
                "['box_height', 'ground_range']")
    speed = abs(orbit.right_m_s)
    if speed > limits.max_lateral_m_s + 1e-9:
        rate = abs(math.radians(orbit.rate_deg_s))
        return (f"orbit.radius_m={orbit.radius_m!r} x orbit.rate_deg_s={orbit.rate_deg_s!r} needs {speed:.2f} m/s "
                f"of lateral speed; allowed radius_m x |rate| <= limits.max_lateral_m_s={limits.max_lateral_m_s:g} "
                f"m/s (at this rate orbit.radius_m <= {limits.max_lateral_m_s / rate:.1f})")
    if abs(orbit.rate_deg_s) > limits.max_yaw_rate_deg_s:
        return (f"orbit.rate_deg_s={orbit.rate_deg_s!r} is out of range; allowed a number in "
                f"-{limits.max_yaw_rate_deg_s:g}..{limits.max_yaw_rate_deg_s:g} (limits.max_yaw_rate_deg_s)")
    return ""


@dataclass(frozen=True)
class FollowConfig:
    """The follow controller's whole configuration (see docs/controller.md for each value and how to tune)."""

    mode: str = "follow"  # follow (keep behind at follow_distance_m) | orbit (circle it: `orbit`)
    distance_mode: str = "box_height"  # box_height | ground_range | yaw_only
    follow_distance_m: float = 10.0  # ground range to keep (ground_range); assumed lock-on range (box_height)
    target_height_ratio: float | None = None  # box height / image height to hold; None = the lock-on height
    altitude_m: float | None = None  # relative altitude to hold; None = the altitude at lock-on
    score_threshold: float = 0.3  # tracker score below this counts as "target not seen"
    reacquire_frames: int = 3  # consecutive frames above the threshold needed to resume following
    max_obs_age_s: float = 0.5  # no new frame for this long while following counts as "not seen"
    bearing_dead_band_deg: float = 1.0  # |bearing error| below this gives no proportional/integral yaw action
    range_dead_band_frac: float = 0.03  # |range error| below this fraction of follow_distance_m: no action
    min_depression_deg: float = 3.0  # ground_range: box bottom closer to the horizon than this gives no range
    target_depth_m: float = 0.0  # ground_range: the target's extent along the line of sight (a car ~4, a person
    #                              ~0.4); the box bottom is its near edge, so half of it is added to reach its centre
    latency_compensation: bool = True  # subtract the yaw turned since the frame's capture from the bearing
    max_dt_s: float = 0.25  # longest step the PIDs integrate over (a stalled pipeline must not wind them up)
    gains: FollowGains = field(default_factory=FollowGains)  # PID gains
    limits: SafetyLimits = field(default_factory=SafetyLimits)  # the safety envelope
    lost: LostTargetConfig = field(default_factory=LostTargetConfig)  # lost-target timings and action
    orbit: OrbitConfig = field(default_factory=OrbitConfig)  # mode orbit: radius and angular speed

    def __post_init__(self) -> None:
        check_choice("mode", self.mode, FOLLOW_MODES)
        check_choice("distance_mode", self.distance_mode, DISTANCE_MODES)
        check_range("follow_distance_m", self.follow_distance_m, 1.0, 500.0)
        if self.target_height_ratio is not None:
            check_range("target_height_ratio", self.target_height_ratio, 0.005, 1.0)
        check_range("score_threshold", self.score_threshold, 0.0, 1.0)
        check_range("reacquire_frames", self.reacquire_frames, 1, 100, integer=True)
        check_range("max_obs_age_s", self.max_obs_age_s, 0.01, 10.0)
        check_range("bearing_dead_band_deg", self.bearing_dead_band_deg, 0.0, 20.0)
        check_range("range_dead_band_frac", self.range_dead_band_frac, 0.0, 0.5)
        check_range("min_depression_deg", self.min_depression_deg, 0.1, 45.0)
        check_range("target_depth_m", self.target_depth_m, 0.0, 50.0)
        if not isinstance(self.latency_compensation, bool):  # not check_choice: 1 == True would pass it
            raise ConfigError(f"latency_compensation={self.latency_compensation!r} is not allowed; allowed one of "
                              "[True, False]")
        check_range("max_dt_s", self.max_dt_s, 0.01, 5.0)
        for name, cls in (("gains", FollowGains), ("limits", SafetyLimits), ("lost", LostTargetConfig),
                          ("orbit", OrbitConfig)):
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise ConfigError(f"{name}={value!r} is not a {cls.__name__}; allowed a mapping of its keys")
            value.validate(name)
        if self.altitude_m is not None:
            check_range("altitude_m", self.altitude_m, self.limits.altitude_floor_m, self.limits.altitude_ceiling_m)
        problem = orbit_problem(self)
        if problem:
            raise ConfigError(problem)

    @property
    def hold_distance_m(self) -> float:
        """The range the distance loop holds: orbit.radius_m in orbit mode, else follow_distance_m."""
        return self.orbit.radius_m if self.mode == "orbit" else self.follow_distance_m

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FollowConfig:
        """Build from a plain mapping (YAML/JSON). Missing keys take defaults; unknown keys are errors."""
        return _from_dict(cls, data, "")

    @classmethod
    def for_autopilot(cls, autopilot: str | None, data: dict[str, Any]) -> FollowConfig:
        """`from_dict` of `data` laid over the autopilot's tune (AUTOPILOT_TUNES; None = the plain defaults)."""
        return cls.from_dict(tuned(autopilot, data))

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict that `from_dict` accepts back unchanged."""
        return dataclasses.asdict(self)


# Per-autopilot tunes (docs/controller.md § Per-autopilot tunes), fitted in flight/sim/harness.py on the vehicles
# fitted to the real autopilots' step responses (../shared/reference/autopilot_traces). A tune sits under the
# station's own `control.follow`: every key the station sets wins. PX4's velocity loop flies ~75 % of a step for
# seconds, so behind a 5 m/s car the setpoint has to lead the vehicle: it may slew as fast as the airframe
# accelerates (4.4 m/s^2, fitted), the catch-up works harder, the lateral limit leaves room for the ~1.37x command
# that an orbit's tangential speed needs, and the orbit's radius integrator works harder against the outward drift
# of its NED integrator at that speed. ArduCopter tracks its setpoints: the defaults are its tune.
AUTOPILOT_TUNES: dict[str, dict[str, dict[str, float]]] = {
    "px4": {"limits": {"max_forward_accel_m_s2": 4.4, "max_lateral_m_s": 4.0}, "gains": {"catch_up_gain": 5.0},
            "orbit": {"radius_ki": 0.5}},
    "ardupilot": {},
}


def tuned(autopilot: str | None, data: dict[str, Any]) -> dict[str, Any]:
    """`data` (a station's control.follow mapping) laid over the autopilot's tune; None = no tune."""
    if autopilot is None:
        return dict(data)
    if autopilot not in AUTOPILOT_TUNES:
        raise ConfigError(f"autopilot={autopilot!r} has no follow tune; allowed one of {sorted(AUTOPILOT_TUNES)}")
    return merge(AUTOPILOT_TUNES[autopilot], data)


def _allowed_types(cls: type, name: str) -> tuple[set[type], bool]:
    hint = typing.get_type_hints(cls)[name]
    args = typing.get_args(hint) or (hint,)
    types = {a for a in args if a is not type(None)}
    return types, type(None) in args


def _from_dict(cls: type, data: Any, prefix: str) -> Any:
    where = prefix.rstrip(".") or "follow config"
    if not isinstance(data, dict):
        raise ConfigError(f"{where}={data!r} is not a mapping; allowed keys: {', '.join(f.name for f in dataclasses.fields(cls))}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(map(str, data)) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown key {prefix}{unknown[0]}={data[unknown[0]]!r}; allowed keys under {where}: {', '.join(fields)}"
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        key = f"{prefix}{name}"
        types, nullable = _allowed_types(cls, name)
        nested = [t for t in types if dataclasses.is_dataclass(t)]
        if nested:
            kwargs[name] = _from_dict(nested[0], value, key + ".")
            continue
        if value is None:
            if not nullable:
                raise ConfigError(f"{key}=None is not allowed; allowed a value of type {'/'.join(t.__name__ for t in types)}")
            kwargs[name] = None
            continue
        if float in types and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)  # a YAML int for a float field; types and ranges are checked on construction
        elif float in types and not isinstance(value, (int, float)):  # '20' (quoted in YAML) is text, not a number
            raise ConfigError(f"{key}={value!r} is not a number ({type(value).__name__}); allowed a number, unquoted")
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except TypeError as exc:  # a wrong argument the checks above missed; still a config error
        raise ConfigError(f"{where}: {exc}") from exc


__all__ = ["AUTOPILOT_TUNES", "DISTANCE_MODES", "FOLLOW_MODES", "LOST_ACTIONS", "REACQUIRE_POLICIES", "FollowConfig", "FollowGains", "LostTargetConfig",
           "OrbitConfig", "orbit_problem", "tuned"]

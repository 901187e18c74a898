"""Ground-station configuration: the strict schema of config/*.yaml, loading, and `followme check-config`.

Unknown keys, wrong types and out-of-range values are errors that name the key, the value and the allowed range.
The `link:` section is `flight.link.config.LinkConfig` plus where to connect; the controller section is validated
by `flight.control.follow_config.FollowConfig.from_dict` (the controller owns it).
"""
from __future__ import annotations

import logging
import math
import re
import sys
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from app.errors import StationConfigError
from app.gcs.config import GcsConfig
from app.problems import describe_problems
from flight.control.checks import merge
from flight.control.follow_config import FollowConfig
from flight.control.gimbal import GimbalConfig
from flight.control.types import CameraModel
from flight.link.config import Autopilot, Backend, LinkConfig
from tracker.config import SGDViTTrackerConfig, TrackerConfigError

log = logging.getLogger(__name__)


class _Strict(BaseModel):
    # strict: '5' is not 5.0 and 'yes' is not true (a YAML int for a float field is fine); frozen; no extras
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, strict=True, allow_inf_nan=False)


class LinkSection(LinkConfig):
    """How to reach the autopilot, and the link's settings: every field but the three below is LinkConfig's own
    (one definition, one set of limits and defaults), strict and frozen like it."""

    # validated field by field inside the station file (each problem listed with its allowed range), not through
    # LinkConfig's __init__, which folds them into one ConfigError
    __init__ = BaseModel.__init__

    url: str = "udpin://0.0.0.0:14540"  # MAVSDK or pymavlink connection URL; "sim" = the built-in simulator
    autopilot: Autopilot = "px4"
    backend: Backend | None = None  # None: mavsdk for PX4, pymavlink for ArduPilot

    def link_config(self) -> LinkConfig:
        """The flight link's LinkConfig: this section without where to connect."""
        return LinkConfig(**self.settings())


class SourceSection(_Strict):
    """The video source: file, image folder, camera index, network stream or GStreamer pipeline."""

    uri: str = "0"  # path, folder, camera index ("0"), rtsp:// udp:// http(s):// URL, or "gst:PIPELINE"
    pace: Literal["realtime", "asap"] = "realtime"  # files/folders: play at their fps, or as fast as processed
    fps: float = Field(30.0, gt=0.0, le=240.0)  # frame rate of image folders (files carry their own)
    loop: bool = False  # restart files at the end
    # live sources: a newest frame already older than this when the tracker is free is passed over for the
    # next one if that is due within a frame interval (fresher observations; 0 = always take the newest)
    max_frame_age_ms: float = Field(15.0, ge=0.0, le=1000.0)
    stall_report_s: float = Field(1.0, gt=0.0, le=60.0)  # no frame for this long: reported as stalled
    reconnect_backoff_s: float = Field(0.5, gt=0.0, le=60.0)  # first reconnect delay, doubled each try
    reconnect_backoff_max_s: float = Field(8.0, gt=0.0, le=600.0)
    max_reconnects: int = Field(1000, ge=0, le=1_000_000)


class CameraSection(_Strict):
    """Pinhole model of the (fixed, body-mounted) camera."""

    hfov_deg: float = Field(80.0, ge=1.0, le=179.0)
    vfov_deg: float = Field(50.0, ge=1.0, le=179.0)
    width_px: int = Field(640, ge=16, le=8192)  # frames are resized to this before tracking
    height_px: int = Field(360, ge=16, le=8192)
    mount_pitch_down_deg: float = Field(30.0, ge=-90.0, le=90.0)

    def model(self) -> CameraModel:
        return CameraModel(
            hfov_deg=self.hfov_deg,
            vfov_deg=self.vfov_deg,
            width_px=self.width_px,
            height_px=self.height_px,
            mount_pitch_down_deg=self.mount_pitch_down_deg,
        )


class GimbalSection(_Strict):
    """A gimbal behind a MAVLink gimbal manager (protocol v2): it pitches the camera to keep the target vertically
    centred while the vehicle keeps yaw and distance (flight.control.gimbal). Without one, the fixed mount (`camera:`)."""

    enabled: Literal["auto", "on", "off"] = "auto"  # auto: use one when found; on: refuse to follow without
    pitch_min_deg: float = Field(-90.0, ge=-180.0, le=180.0)  # within the device's own range as well
    pitch_max_deg: float = Field(10.0, ge=-180.0, le=180.0)
    max_rate_deg_s: float = Field(30.0, ge=0.1, le=360.0)  # the pitch setpoint moves at most this fast
    gain: float = Field(0.6, ge=0.01, le=1.0)  # fraction of a frame's vertical error corrected per frame

    @model_validator(mode="after")
    def _pitch_order(self) -> GimbalSection:
        if self.pitch_min_deg >= self.pitch_max_deg:
            raise ValueError(f"pitch_min_deg={self.pitch_min_deg} must be below pitch_max_deg={self.pitch_max_deg}")
        return self

    def model(self) -> Any:
        return GimbalConfig(enabled=self.enabled, pitch_min_deg=self.pitch_min_deg, pitch_max_deg=self.pitch_max_deg,
                            max_rate_deg_s=self.max_rate_deg_s, gain=self.gain)


class TrackerSection(_Strict):
    """Which tracker, with which weights."""

    name: Literal["sgdvit", "nano", "mil", "oracle"] = "sgdvit"  # oracle: ground truth (synthetic world only)
    checkpoint: str | None = None  # None: the shipped default weights
    precision: Literal["bf16", "fp32"] = "bf16"
    device: str = "cpu"
    min_box_px: float = Field(4.0, ge=1.0, le=1000.0)  # smaller selections are refused
    nano_model_dir: str | None = None  # NanoTrack ONNX folder (None: $FOLLOWME_NANO_MODEL)
    # threads of the tracking step (torch for SGDViT, OpenCV for NanoTrack / MIL; None: the library's own, one per
    # core): 1 leaves the other core to the loop's other work (the world, the autopilot, the recorder); in the
    # demo on 2 cores it gave track() p95 18 ms against 30 ms with 2, and no frame dropped while following
    threads: int | None = Field(1, ge=1, le=256)
    # SGDViT tracking-step hyper-parameters (tracker.config.SGDViTTrackerConfig; when absent, the weights' own
    # values, else the reference's): window_influence, penalty_k, lr, context_amount, cls1_weight, cls2_weight,
    # min_size_px, large_target_frac, verify_low, verify_high, verify_slack_cells
    postprocess: dict[str, int | float] = Field(default_factory=dict)
    # the lost-target search (tracker.reacquire.ReacquireConfig keys: crops_per_frame, budget_ms, confirm_frames,
    # verify_min, ...; absent: its defaults); whether a proposal is taken is control.follow.lost.reacquire
    reacquire: dict[str, Any] = Field(default_factory=dict)

    @field_validator("reacquire")
    @classmethod
    def _known_reacquire_keys(cls, value: dict[str, Any]) -> dict[str, Any]:
        from tracker.reacquire import (
            ReacquireConfig,  # torch, through tracker.inference: not for check-config
        )

        try:
            ReacquireConfig.from_dict(value)
        except (TrackerConfigError, TypeError) as exc:
            raise ValueError(str(exc)) from None
        return value

    @field_validator("postprocess")
    @classmethod
    def _known_hyperparameters(cls, value: dict[str, int | float]) -> dict[str, int | float]:
        try:
            SGDViTTrackerConfig.from_kwargs(**value)
        except TrackerConfigError as exc:
            raise ValueError(str(exc)) from None
        return value


_BOX_RE = re.compile(r"^\s*([^,]+),([^,]+),([^,]+),([^,]+?)\s*(n?)\s*$")


def parse_box(text: str) -> tuple[tuple[float, float, float, float], bool]:
    """Parse "X,Y,W,H" (pixels) or "X,Y,W,Hn" (normalized 0..1) into (box, normalized)."""
    match = _BOX_RE.match(text)
    if not match:
        raise ValueError(f"box {text!r} must be X,Y,W,H in pixels or X,Y,W,Hn normalized (suffix n)")
    try:
        values = tuple(float(v) for v in match.groups()[:4])
    except ValueError as exc:
        raise ValueError(f"box {text!r}: {exc}") from None
    normalized = match.group(5) == "n"
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"box {text!r} has non-finite values")
    if values[2] <= 0 or values[3] <= 0:
        raise ValueError(f"box {text!r} needs positive width and height")
    if normalized and not all(0.0 <= v <= 1.0 for v in values):
        raise ValueError(f"normalized box {text!r} must lie in 0..1")
    return values, normalized  # type: ignore[return-value]


class TargetSection(_Strict):
    """Target selection at start (otherwise the operator selects it from a ground station)."""

    box: str | None = None  # "X,Y,W,H" pixels or "X,Y,W,Hn" normalized; None = wait for the operator
    at_time_s: float = Field(0.0, ge=0.0, le=36000.0)  # apply the box to the frame at this stream time
    auto_follow: bool = False  # start following right after lock-on, without operator confirmation

    @field_validator("box")
    @classmethod
    def _check_box(cls, value: str | None) -> str | None:
        if value is not None:
            parse_box(value)
        return value


class ControlSection(_Strict):
    """Controller scheduling and app-level safety; `follow` is the controller's own FollowConfig."""

    schedule: Literal["fixed_rate", "per_frame"] = "fixed_rate"  # per_frame: one step per tracked frame
    rate_hz: float = Field(20.0, ge=2.0, le=200.0)  # fixed-rate controller loop
    wake_on_frame: bool = True  # fixed_rate: also step at once when a new observation arrives (lower latency)
    video_stall_hover_s: float = Field(0.3, gt=0.0, le=10.0)  # no frame for this long: zero velocity
    video_stall_hold_s: float = Field(3.0, gt=0.0, le=120.0)  # no frame for this long: stop follow, hold
    follow: dict[str, Any] = Field(default_factory=dict)  # flight.control.follow_config.FollowConfig.from_dict

    @model_validator(mode="after")
    def _stall_order(self) -> ControlSection:
        if self.video_stall_hold_s <= self.video_stall_hover_s:
            raise ValueError(
                f"video_stall_hold_s={self.video_stall_hold_s} must exceed "
                f"video_stall_hover_s={self.video_stall_hover_s}"
            )
        return self


class RecordingSection(_Strict):
    """What a run writes beside its log."""

    out_dir: str = "runs/{station}-{time}"  # {station}, {time} are filled in
    video: bool = True  # annotated video (mp4)
    video_fps: float = Field(30.0, gt=0.0, le=240.0)  # nominal rate (keyframe interval); each frame keeps its own time
    plots: bool = True  # PNG plots at the end
    annotate_every_frame: bool = True  # False: annotate only frames that are recorded or viewed


class MissionSection(_Strict):
    """What the application does with the vehicle around the follow (SITL, demo); field stations take off by hand."""

    takeoff: bool = False  # arm and take off before following
    takeoff_alt_m: float = Field(10.0, ge=1.0, le=120.0)
    duration_s: float | None = Field(None, gt=0.0, le=36000.0)  # stop after this long (None: until the video ends)
    end_action: Literal["hold", "land", "rtl", "none"] = "hold"
    land_timeout_s: float = Field(90.0, gt=0.0, le=3600.0)  # fly: wait this long for touch-down after `land`


class SimSection(_Strict):
    """The built-in simulated autopilot (demo, replay, tests)."""

    # sim time / wall time; auto = as fast as the pipeline keeps up
    speedup: Annotated[float, Field(ge=0.05, le=10.0)] | Literal["auto"] = "auto"
    max_speedup: float = Field(2.0, gt=0.0, le=10.0)
    min_speedup: float = Field(0.2, gt=0.0, le=10.0)
    wall_budget_s: float | None = Field(140.0, gt=10.0, le=36000.0)  # auto: never slower than this run time
    boot_delay_s: float = Field(0.3, ge=0.0, le=30.0)
    ekf_gps_delay_s: float = Field(1.0, ge=0.0, le=120.0)
    gimbal: bool = False  # the simulated autopilot has a gimbal (PX4 MNT_MODE_IN/OUT 4/2, ArduPilot MNT1_TYPE 1)


class OccluderSection(_Strict):
    """A stretch of sim time during which the target is hidden (e.g. under trees)."""

    start_s: float = Field(ge=0.0, le=36000.0)
    duration_s: float = Field(gt=0.0, le=36000.0)


class LookAwaySection(_Strict):
    """A stretch of sim time during which the camera looks `yaw_deg` away from where the vehicle points (a gust,
    a yaw hold): the target leaves the frame and comes back (re-acquisition scenes)."""

    start_s: float = Field(ge=0.0, le=36000.0)
    duration_s: float = Field(gt=0.0, le=36000.0)
    yaw_deg: float = Field(60.0, ge=-180.0, le=180.0)


class TwinSection(_Strict):
    """A second object of the target's kind that appears at `start_s` for `duration_s`, `right_m` / `ahead_m`
    from where the target is then (ahead = along its heading): the distractor a re-acquisition must not take."""

    start_s: float = Field(ge=0.0, le=36000.0)
    duration_s: float = Field(gt=0.0, le=36000.0)
    right_m: float = Field(6.0, ge=-100.0, le=100.0)
    ahead_m: float = Field(0.0, ge=-100.0, le=100.0)
    same_color: bool = False  # the target's own colour (hardest); else another plausible colour


class WorldSection(_Strict):
    """The synthetic world (demo, closed-loop tests)."""

    seed: int = Field(7, ge=0, le=2**31 - 1)
    target_kind: Literal["car", "person"] = "car"
    path: Literal["loop", "straight", "figure8", "zigzag"] = "loop"
    target_speed_m_s: float = Field(3.0, ge=0.0, le=20.0)
    start_range_m: float = Field(22.0, ge=3.0, le=200.0)  # ground distance from vehicle to target at start
    distractors: int = Field(4, ge=0, le=50)
    occlusions: list[OccluderSection] = Field(default_factory=list)
    leave_at_s: float | None = Field(None, ge=0.0, le=36000.0)  # the target drives away out of view for good
    look_away: list[LookAwaySection] = Field(default_factory=list)  # the target out of frame for a while
    twins: list[TwinSection] = Field(default_factory=list)  # same-kind distractors shown for a while
    px_per_m: float = Field(8.0, ge=1.0, le=40.0)
    extent_m: float = Field(400.0, ge=50.0, le=5000.0)
    # render in a child process (frames through shared memory: app/world/process.py), off the tracker's core/GIL
    render_process: bool = True


class StationConfig(_Strict):
    """A whole ground-station file."""

    station: str = Field("station", min_length=1, max_length=64)
    link: LinkSection = Field(default_factory=LinkSection)
    source: SourceSection = Field(default_factory=SourceSection)
    camera: CameraSection = Field(default_factory=CameraSection)
    gimbal: GimbalSection = Field(default_factory=GimbalSection)
    tracker: TrackerSection = Field(default_factory=TrackerSection)
    target: TargetSection = Field(default_factory=TargetSection)
    control: ControlSection = Field(default_factory=ControlSection)
    mission: MissionSection = Field(default_factory=MissionSection)
    recording: RecordingSection = Field(default_factory=RecordingSection)
    sim: SimSection | None = None
    world: WorldSection | None = None
    gcs: dict[str, Any] | None = None  # app.gcs.config.GcsConfig (validated by it when installed)

    def follow_config(self) -> Any:
        """The controller's FollowConfig: `control.follow` over the link's autopilot's tune (raises ConfigError)."""
        import dataclasses

        config = FollowConfig.for_autopilot(self.link.autopilot, dict(self.control.follow))
        # The controller plans within the tighter of its own limits and the link's last-line clamp, so that it
        # never integrates against a clamp it does not know about.
        lim = config.limits
        link = self.link
        tighter = dataclasses.replace(
            lim,
            max_forward_m_s=min(lim.max_forward_m_s, link.max_forward_m_s),
            max_backward_m_s=min(lim.max_backward_m_s, link.max_backward_m_s),
            max_lateral_m_s=min(lim.max_lateral_m_s, link.max_lateral_m_s),
            max_up_m_s=min(lim.max_up_m_s, link.max_vertical_m_s),
            max_down_m_s=min(lim.max_down_m_s, link.max_vertical_m_s),
            max_yaw_rate_deg_s=min(lim.max_yaw_rate_deg_s, link.max_yawspeed_deg_s),
        )
        return dataclasses.replace(config, limits=tighter)

    def gcs_config(self) -> Any | None:
        if self.gcs is None:
            return None
        return GcsConfig.model_validate(self.gcs)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


def validate_dict(data: Any, source: str = "<config>", check_sections: bool = True) -> StationConfig:
    """Validate a parsed YAML mapping. Raises StationConfigError listing every problem."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise StationConfigError(source, [f"(top level) = {type(data).__name__}: must be a mapping of sections"])
    try:
        config = StationConfig.model_validate(data)
    except ValidationError as exc:
        raise StationConfigError(source, describe_problems(exc, StationConfig)) from None
    if check_sections:
        problems = []
        try:
            config.follow_config()
        except ImportError:
            log.warning("flight.control.controller not importable; control.follow not checked")
        except (ValueError, TypeError, KeyError) as exc:
            problems.append(f"control.follow: {exc}")
        if config.gcs is not None:
            try:
                config.gcs_config()
            except ValidationError as exc:
                problems.extend(describe_problems(exc, GcsConfig, ("gcs",)))
            except (ValueError, TypeError) as exc:
                problems.append(f"gcs: {exc}")
        if problems:
            raise StationConfigError(source, problems)
    return config


def load(path: str | Path, overrides: dict[str, Any] | None = None, check_sections: bool = True) -> StationConfig:
    """Load and validate a station YAML file; `overrides` is a nested dict merged on top."""
    path = Path(path)
    if not path.exists():
        known = ", ".join(known_stations())
        raise StationConfigError(str(path), [f"no such station file; give a path or one of the known station names: {known}"])
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise StationConfigError(str(path), [f"cannot read the file: {exc}"]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        # the parser read a string, so its marks name "<unicode string>": name the file instead
        text = " ".join(str(exc).replace('"<unicode string>"', f'"{path}"').split())
        raise StationConfigError(str(path), [f"not valid YAML: {text}"]) from None
    if overrides:
        data = merge(data or {}, overrides)
    return validate_dict(data, str(path), check_sections=check_sections)


def packaged_config_dir() -> Path:
    """The station files that travel with the package (a plain `pip install .` puts config/ in app/stations/)."""
    return Path(__file__).resolve().parent / "stations"


def config_dir() -> Path:
    """The station files: the checkout's config/ folder, or the packaged copy."""
    checkout = Path(__file__).resolve().parent.parent / "config"
    if (checkout / "demo.yaml").is_file():
        return checkout
    return packaged_config_dir()


def resolve_station(name_or_path: str) -> tuple[Path, str]:
    """(path, where it was found) of a station file given as a path or a bare name.

    A bare name is looked up in ./config/ of the working directory first (a local edit wins), then in the
    checkout the package runs from, then in the packaged copy."""
    path = Path(name_or_path)
    # a bare name is a station name even when a folder of that name lies here (a run folder `--out demo`)
    if path.is_file() or path.suffix in (".yaml", ".yml") or len(path.parts) > 1:
        return path, "as given"
    for folder, origin in _station_folders():
        found = folder / f"{name_or_path}.yaml"
        if found.is_file():
            return found, origin
    return Path.cwd() / "config" / f"{name_or_path}.yaml", "not found"


def _station_folders() -> list[tuple[Path, str]]:
    """Where bare station names are looked up, in order, each with how a run names it; the checkout's config/
    only when there is a checkout (installed, config_dir() is the packaged copy and is named so)."""
    folders = [(Path.cwd() / "config", "local config/")]
    if config_dir() != packaged_config_dir():
        folders.append((config_dir(), "checkout config/"))
    folders.append((packaged_config_dir(), "packaged copy"))
    return folders


def known_stations() -> list[str]:
    """The bare station names resolve_station finds (every folder it looks in), sorted."""
    return sorted({p.stem for folder, _ in _station_folders() if folder.is_dir() for p in folder.glob("*.yaml")})


def station_path(name_or_path: str) -> Path:
    """A path as given, or the station file of a bare name (see resolve_station)."""
    return resolve_station(name_or_path)[0]


def announce_station(command: str, name_or_path: str) -> Path:
    """Resolve a station file and say on stderr which one this run uses."""
    path, origin = resolve_station(name_or_path)
    shown = path.resolve() if path.exists() else path
    print(f"followme {command}: station file {shown} ({origin})", file=sys.stderr)
    return path

"""The synthetic world of the demo and the closed-loop tests: a scripted target on the procedural ground of
`tracker.synthetic.AerialScene`, distractors, occlusions, and a camera that rides on the simulated vehicle.

Clocking (lock-step in simulated time): frame k is rendered when the simulated autopilot's clock reaches
t0 + k / fps, from the vehicle pose at that instant, and the target's position at the same simulated time.
The pipeline runs on the mission clock (wall time x the sim's speed-up), so a slower machine only means a
smaller speed-up (chosen by calibration), not a different closed loop.
"""
from __future__ import annotations

import abc
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from app.ingest import Frame, FrameMailbox
from tracker.synthetic import AerialScene, SceneObject, make_object, random_color_bgr
from tracker.types import BoxXYWH

log = logging.getLogger(__name__)

_PATH_DT_S = 0.02
_PATH_KEEP_STEPS = 6000  # 120 s of path behind the newest point: a long flight's path stays bounded


# The world renders with the tracker package's scene; what it reads of the vehicle side is stated here as
# Protocols (flight.sim.vehicle.VehicleTruth, flight.control.types.VehicleState and CameraModel fit them), so that only
# app.pipeline joins tracker and flight (tests/test_architecture.py).
class CameraView(Protocol):
    """The camera the world renders through (flight.control.types.CameraModel fits)."""

    @property
    def hfov_deg(self) -> float: ...

    @property
    def width_px(self) -> int: ...

    @property
    def height_px(self) -> int: ...

    @property
    def mount_pitch_down_deg(self) -> float: ...


class _Attitude(Protocol):
    @property
    def yaw_deg(self) -> float: ...

    @property
    def roll_deg(self) -> float: ...

    @property
    def pitch_deg(self) -> float: ...


class VehiclePose(_Attitude, Protocol):
    """Where the camera's vehicle is at a simulated time (flight.sim.vehicle.VehicleTruth fits), NED, z down."""

    @property
    def time_s(self) -> float: ...

    @property
    def north_m(self) -> float: ...

    @property
    def east_m(self) -> float: ...

    @property
    def down_m(self) -> float: ...


class Telemetry(_Attitude, Protocol):
    """The part of a link's vehicle state the telemetry-driven world reads (flight.control.types.VehicleState fits)."""

    @property
    def ned_position_m(self) -> tuple[float, float, float]: ...


@dataclass(frozen=True)
class Pose:
    """A VehiclePose taken from telemetry."""

    time_s: float
    north_m: float
    east_m: float
    down_m: float
    yaw_deg: float
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    camera_pitch_down_deg: float = math.nan  # the gimbal's reported pitch (down positive); NaN: the fixed mount


def through_gimbal(truth: VehiclePose, gimbal_pitch_deg: float) -> VehiclePose:
    """`truth` with the camera on a gimbal at this reported pitch (MAVLink: up positive); unchanged when NaN."""
    if not math.isfinite(gimbal_pitch_deg):
        return truth
    return Pose(time_s=truth.time_s, north_m=truth.north_m, east_m=truth.east_m, down_m=truth.down_m,
                yaw_deg=truth.yaw_deg, roll_deg=truth.roll_deg, pitch_deg=truth.pitch_deg,
                camera_pitch_down_deg=-gimbal_pitch_deg)


@dataclass(frozen=True)
class TargetPose:
    north_m: float
    east_m: float
    heading_deg: float
    speed_m_s: float
    visible: bool  # False while occluded or after it has left for good


class TargetPath:
    """A scripted ground path: heading rate and speed as functions of time, integrated once on a fine grid."""

    def __init__(self, kind: str, speed_m_s: float, start_north_m: float, start_east_m: float,
                 start_heading_deg: float = 90.0) -> None:
        self.kind = kind
        self.speed_m_s = speed_m_s
        self._t = [0.0]
        self._n = [start_north_m]
        self._e = [start_east_m]
        self._h = [start_heading_deg]
        self._base = 0  # grid index of the oldest point still kept (older ones are dropped as time goes on)

    def _heading_rate_deg_s(self, t_s: float) -> float:
        v = max(self.speed_m_s, 1e-6)
        if self.kind == "loop":  # a circle of radius 45 m
            return math.degrees(v / 45.0)
        if self.kind == "figure8":  # alternate circles of radius 35 m
            lap_s = 2 * math.pi * 35.0 / v
            return math.degrees(v / 35.0) * (1.0 if (t_s // lap_s) % 2 == 0 else -1.0)
        if self.kind == "zigzag":  # turn 60 deg every 12 s, alternating
            phase = t_s % 24.0
            if 10.0 <= phase < 12.0:
                return 30.0
            if 22.0 <= phase < 24.0:
                return -30.0
            return 0.0
        return 0.0  # straight

    def _extend(self, t_s: float) -> None:
        while self._t[-1] < t_s:
            t = self._t[-1]
            h = self._h[-1] + self._heading_rate_deg_s(t) * _PATH_DT_S
            psi = math.radians(0.5 * (h + self._h[-1]))
            self._n.append(self._n[-1] + self.speed_m_s * math.cos(psi) * _PATH_DT_S)
            self._e.append(self._e[-1] + self.speed_m_s * math.sin(psi) * _PATH_DT_S)
            self._h.append(h % 360.0)
            self._t.append(t + _PATH_DT_S)
        if len(self._t) > 2 * _PATH_KEEP_STEPS:
            for seq in (self._t, self._n, self._e, self._h):
                del seq[:_PATH_KEEP_STEPS]
            self._base += _PATH_KEEP_STEPS

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(north_m, east_m, heading_deg) at path time t_s (0 before the start)."""
        t_s = max(0.0, t_s)
        self._extend(t_s + _PATH_DT_S)
        i = min(max(int(t_s / _PATH_DT_S) - self._base, 0), len(self._t) - 2)
        f = (t_s - self._t[i]) / _PATH_DT_S
        n = self._n[i] + f * (self._n[i + 1] - self._n[i])
        e = self._e[i] + f * (self._e[i + 1] - self._e[i])
        return n, e, self._h[i]


class SyntheticWorld:
    """Ground, target, distractors; renders the camera view of a vehicle pose at a simulated time."""

    def __init__(self, config: object, camera: CameraView, vehicle_start: tuple[float, float] = (0.0, 0.0),
                 gimbal: bool = True, vehicle_heading_deg: float = 0.0) -> None:
        self.config = config
        self.camera = camera
        self.gimbal = gimbal
        rng = np.random.default_rng(config.seed)  # type: ignore[attr-defined]
        self.scene = AerialScene(config.seed, extent_m=config.extent_m, px_per_m=config.px_per_m)  # type: ignore[attr-defined]
        # the target starts start_range_m straight ahead of the vehicle, crossing from left to right
        psi = math.radians(vehicle_heading_deg)
        n0 = vehicle_start[0] + config.start_range_m * math.cos(psi)  # type: ignore[attr-defined]
        e0 = vehicle_start[1] + config.start_range_m * math.sin(psi)  # type: ignore[attr-defined]
        self.path = TargetPath(config.path, config.target_speed_m_s, n0, e0,  # type: ignore[attr-defined]
                               (vehicle_heading_deg + 90.0) % 360.0)
        self.target_kind = config.target_kind  # type: ignore[attr-defined]
        self.target_color = (40, 40, 220) if self.target_kind == "car" else (30, 160, 230)
        self._release_time_s: float | None = None
        self._lock = threading.Lock()
        # distractors: parked vehicles and people scattered around the first part of the path
        self.distractors: list[SceneObject] = []
        for _ in range(config.distractors):  # type: ignore[attr-defined]
            kind = str(rng.choice(["car", "car", "truck", "person"]))
            dn, de = rng.uniform(-35, 35), rng.uniform(-35, 35)
            if math.hypot(dn, de) < 9.0:
                dn += 12.0 * np.sign(dn or 1.0)
            self.distractors.append(
                make_object(kind, n0 + dn, e0 + de, float(rng.uniform(0, 360)), random_color_bgr(rng))
            )
        self.twins = self._place_twins()

    def _place_twins(self) -> list[tuple[float, float, SceneObject]]:
        """(start, end path s, object) of each `world.twins` entry, placed from the target's scripted path."""
        rng = np.random.default_rng(self.config.seed + 1)  # type: ignore[attr-defined]
        out: list[tuple[float, float, SceneObject]] = []
        for tw in getattr(self.config, "twins", []):
            n, e, h = self.path.at(tw.start_s)
            psi = math.radians(h)
            n += tw.ahead_m * math.cos(psi) - tw.right_m * math.sin(psi)
            e += tw.ahead_m * math.sin(psi) + tw.right_m * math.cos(psi)
            color = self.target_color
            while not tw.same_color and color == self.target_color:
                color = random_color_bgr(rng)
            out.append((tw.start_s, tw.start_s + tw.duration_s, make_object(self.target_kind, n, e, h, color)))
        return out

    def _path_time(self, sim_time_s: float) -> float | None:
        """Time along the target's path (None before it is released)."""
        with self._lock:
            release = self._release_time_s
        return None if release is None else max(0.0, sim_time_s - release)

    def look_away_deg(self, sim_time_s: float) -> float:
        """The camera's yaw away from the vehicle's at this time (`world.look_away`), 0 outside those stretches."""
        path_t = self._path_time(sim_time_s)
        if path_t is None:
            return 0.0
        return sum(la.yaw_deg for la in getattr(self.config, "look_away", [])
                   if la.start_s <= path_t < la.start_s + la.duration_s)

    def release_target(self, sim_time_s: float) -> None:
        """The target starts moving along its path at this simulated time (it waits until then)."""
        with self._lock:
            if self._release_time_s is None:
                self._release_time_s = sim_time_s

    def target_pose(self, sim_time_s: float) -> TargetPose:
        with self._lock:
            release = self._release_time_s
        path_t = 0.0 if release is None else max(0.0, sim_time_s - release)
        n, e, h = self.path.at(path_t)
        visible = True
        if release is not None:
            for occ in self.config.occlusions:  # type: ignore[attr-defined]
                if occ.start_s <= path_t < occ.start_s + occ.duration_s:
                    visible = False
            leave = self.config.leave_at_s  # type: ignore[attr-defined]
            if leave is not None and path_t >= leave:
                visible = False
        speed = self.path.speed_m_s if release is not None else 0.0
        return TargetPose(n, e, h, speed, visible)

    def render(self, truth: VehiclePose, sim_time_s: float | None = None) -> tuple[np.ndarray, dict]:
        """The camera image from `truth` and the ground truth of the frame (target box, range, bearing)."""
        t = truth.time_s if sim_time_s is None else sim_time_s
        pose = self.target_pose(t)
        path_t = self._path_time(t)
        twins = [obj for start, end, obj in self.twins if path_t is not None and start <= path_t < end]
        objects = list(self.distractors) + twins
        target_index = None
        if pose.visible:
            target_index = len(objects)
            objects.append(make_object(self.target_kind, pose.north_m, pose.east_m, pose.heading_deg,
                                       self.target_color))
        pitch_down = self.camera.mount_pitch_down_deg
        roll = 0.0
        gimbal_down = getattr(truth, "camera_pitch_down_deg", math.nan)
        if math.isfinite(gimbal_down):  # a gimbal (pitch and roll stabilised) at its reported pitch
            pitch_down = gimbal_down
        elif not self.gimbal:
            pitch_down -= truth.pitch_deg
            roll = truth.roll_deg
        alt = max(-truth.down_m, 0.3)
        image, boxes = self.scene.render(
            objects, truth.north_m, truth.east_m, alt, truth.yaw_deg + self.look_away_deg(t), pitch_down, self.camera.hfov_deg,
            self.camera.width_px, self.camera.height_px, cam_roll_deg=roll,
        )
        box: BoxXYWH | None = boxes[target_index] if target_index is not None else None
        dn, de = pose.north_m - truth.north_m, pose.east_m - truth.east_m
        info = {
            "sim_time_s": t,
            "box": None if box is None else list(box.as_tuple()),
            "twin_boxes": [list(b.as_tuple()) for b in boxes[len(self.distractors):len(self.distractors) + len(twins)]
                           if b is not None],
            "target_visible": pose.visible,
            "target_ned_m": [pose.north_m, pose.east_m],
            "vehicle_ned_m": [truth.north_m, truth.east_m, truth.down_m],
            "vehicle_yaw_deg": truth.yaw_deg,
            "range_m": math.hypot(dn, de),
            "bearing_deg": (math.degrees(math.atan2(de, dn)) - truth.yaw_deg + 540.0) % 360.0 - 180.0,
        }
        return image, info


class _RenderedSource(abc.ABC):
    """What both world sources share: a render thread feeding a latest-frame mailbox, stop, and the stats that
    the pipeline reads like any video source's."""

    THREAD_NAME = "world"

    def _init_rendering(self) -> None:
        self.mailbox = FrameMailbox(lossless=False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_rendered = 0
        self.render_s: deque[float] = deque(maxlen=10_000)  # the newest renders' times (median, stats)
        self.error = ""
        self.ended = False

    def _start_thread(self) -> None:
        self._thread = threading.Thread(target=self._run, name=self.THREAD_NAME, daemon=True)
        self._thread.start()

    @abc.abstractmethod
    def _run(self) -> None:
        """The render loop (each source its own)."""

    def stop(self) -> None:
        self._stop.set()
        self.mailbox.close()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def stats(self) -> dict:
        return {
            "frames_read": self.frames_rendered,
            "frames_delivered": self.mailbox.delivered,
            "frames_dropped": self.mailbox.dropped,
            "frames_corrupt": 0,
            "stalls": 0,
            "reconnects": 0,
            "ended": self.ended,
            "error": self.error,
            "render_ms_median": float(np.median(self.render_s) * 1000.0) if self.render_s else None,
        }


class WorldSource(_RenderedSource):
    """A frame source rendering the world at `fps` in simulated time, from the simulated autopilot's pose.

    `truth_fn()` returns the vehicle truth (with its sim time); `clock()` is the pipeline's mission clock.
    Frames that the pipeline has not taken when the next is ready are dropped and counted (latest-frame mailbox).
    """

    def __init__(self, world: SyntheticWorld, truth_fn: Callable[[], VehiclePose], clock: Callable[[], float],
                 speedup: float, fps: float = 30.0, duration_s: float | None = None,
                 stall: Callable[[float], float] | None = None) -> None:
        self.world = world
        self.truth_fn = truth_fn
        self.clock = clock
        self.speedup = speedup
        self.fps = fps
        self.duration_s = duration_s
        self.stall = stall  # fault injection: f(sim_time) -> seconds to freeze the stream (0 = none)
        self._init_rendering()
        self.start_sim_time_s: float | None = None

    def start(self) -> None:
        self._start_thread()

    def _wait_sim_time(self, target_s: float) -> bool:
        while not self._stop.is_set():
            now = self.truth_fn().time_s
            if now >= target_s:
                return True
            self._stop.wait(min(0.05, max(0.0005, (target_s - now) / self.speedup)))
        return False

    def _render(self, truth: VehiclePose) -> tuple[np.ndarray, dict] | None:
        """One frame from `truth`, timed (render_s, and `render_ms` in its ground truth); app.world.process
        renders it in another process instead."""
        started = time.perf_counter()
        image, info = self.world.render(truth)
        self.render_s.append(time.perf_counter() - started)
        info["render_ms"] = self.render_s[-1] * 1000.0
        return image, info

    def _run(self) -> None:
        try:
            t0 = self.truth_fn().time_s
            self.start_sim_time_s = t0
            k = 0
            while not self._stop.is_set():
                t_k = t0 + k / self.fps
                if self.duration_s is not None and t_k - t0 > self.duration_s:
                    break
                if not self._wait_sim_time(t_k):
                    break
                if self.stall is not None:
                    freeze_s = self.stall(t_k)
                    if freeze_s > 0:
                        if not self._wait_sim_time(t_k + freeze_s):
                            break
                        k += round(freeze_s * self.fps)
                        continue
                truth = self.truth_fn()
                rendered = self._render(truth)
                if rendered is None:  # nothing for this slot (app.world.process: the frame was lost)
                    k += 1
                    continue
                image, info = rendered
                capture = self.clock()
                frame = Frame(image, k, capture, truth.time_s - t0, truth=info)
                self.frames_rendered += 1
                if not self.mailbox.put(frame):
                    break
                # skip the slots the render itself overran (the stream stays on the 1/fps grid)
                k = max(k + 1, math.floor((self.truth_fn().time_s - t0) * self.fps) + 0)
        except Exception as exc:
            log.exception("world source failed")
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.ended = True
            self.mailbox.close()


def pose_from_state(state: Telemetry, time_s: float) -> Pose | None:
    """The camera pose the world renders from, taken from the link's telemetry (None until it has a position)."""
    n, e, d = state.ned_position_m
    if not all(math.isfinite(v) for v in (n, e, d, state.yaw_deg)):
        return None
    roll = state.roll_deg if math.isfinite(state.roll_deg) else 0.0
    pitch = state.pitch_deg if math.isfinite(state.pitch_deg) else 0.0
    gimbal_pitch = getattr(state, "gimbal_pitch_deg", math.nan)
    return Pose(time_s=time_s, north_m=n, east_m=e, down_m=d, yaw_deg=state.yaw_deg % 360.0, roll_deg=roll,
                pitch_deg=pitch, camera_pitch_down_deg=-gimbal_pitch)


class TelemetryWorldSource(_RenderedSource):
    """The synthetic world for `fly` against any autopilot: each frame is rendered from the link's telemetry
    (position, attitude) and the camera model, at `fps` of wall-clock time (1x), never from simulator internals.

    The world is anchored where the vehicle is when the source starts (after any take-off): the target waits
    `world.start_range_m` straight ahead and drives its scripted path once `release_target()` is called.
    """

    def __init__(self, world_config: object, camera: CameraView, state_fn: Callable[[], Telemetry],
                 clock: Callable[[], float], fps: float = 30.0, pose_timeout_s: float = 10.0) -> None:
        self.world_config = world_config
        self.camera = camera
        self.state_fn = state_fn
        self.clock = clock
        self.fps = fps
        self.pose_timeout_s = pose_timeout_s
        self.world: SyntheticWorld | None = None
        self._init_rendering()
        self._t0 = time.monotonic()
        self._pending_release = False

    def world_time_s(self) -> float:
        return time.monotonic() - self._t0

    def release_target(self) -> None:
        if self.world is not None:
            self.world.release_target(self.world_time_s())
        else:
            self._pending_release = True

    THREAD_NAME = "world-telemetry"

    def start(self) -> None:
        self._t0 = time.monotonic()
        self._start_thread()

    def _pose(self) -> Pose | None:
        return pose_from_state(self.state_fn(), self.world_time_s())

    def _run(self) -> None:
        try:
            deadline = time.monotonic() + self.pose_timeout_s
            pose = self._pose()
            while pose is None:
                if self._stop.is_set() or time.monotonic() > deadline:
                    self.error = f"no position in the telemetry within {self.pose_timeout_s:g} s"
                    log.error("world source: %s", self.error)
                    return
                self._stop.wait(0.05)
                pose = self._pose()
            self.world = SyntheticWorld(self.world_config, self.camera, (pose.north_m, pose.east_m),
                                        vehicle_heading_deg=pose.yaw_deg)
            if self._pending_release:
                self.world.release_target(self.world_time_s())
            log.info("world anchored at N %.1f E %.1f heading %.0f deg (from telemetry)", pose.north_m,
                     pose.east_m, pose.yaw_deg)
            period = 1.0 / self.fps
            start = time.monotonic()
            k = 0
            while not self._stop.is_set():
                due = start + k * period
                wait = due - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    break
                pose = self._pose()
                if pose is None:  # telemetry gone: no frame rather than a frame from a made-up pose
                    k += 1
                    continue
                started = time.perf_counter()
                image, info = self.world.render(pose)
                self.render_s.append(time.perf_counter() - started)
                frame = Frame(image, k, self.clock(), k * period, truth=info)
                self.frames_rendered += 1
                if not self.mailbox.put(frame):
                    break
                # skip the slots the render overran (the stream stays on the wall-clock 1/fps grid)
                k = max(k + 1, math.floor((time.monotonic() - start) / period))
        except Exception as exc:
            log.exception("world source failed")
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.ended = True
            self.mailbox.close()


__all__ = ["CameraView", "Pose", "SyntheticWorld", "TargetPath", "TargetPose", "Telemetry", "TelemetryWorldSource",
           "VehiclePose", "WorldSource", "pose_from_state", "through_gimbal"]

"""Seeded loss episodes for re-acquisition: the procedural aerial scenes of tracker.synthetic seen from a hovering
camera, with the target hidden behind an occluder, driving out of the frame and back, or with a same-kind distractor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tracker.synthetic import (
    KIND_SIZE_M,
    AerialScene,
    SceneObject,
    camera_rotation,
    intrinsics,
    random_color_bgr,
)
from tracker.types import BoxXYWH, TrackerError

LOSS_SCENARIOS = ("occluder", "leave_frame", "distractor")
VISIBLE_FRAC = 0.5  # the target counts as visible again when at least this fraction of its box is in view


@dataclass(frozen=True)
class EpisodeFrame:
    """One frame of a LossEpisode with its ground truth."""

    image: np.ndarray  # HxWx3 uint8 BGR
    target_box: BoxXYWH | None  # tight box of the target's rendered pixels in the frame (None: out of frame)
    target_visible_frac: float  # fraction of the target's box in view and not behind the occluder
    distractor_box: BoxXYWH | None


def _box_area(box: BoxXYWH | None) -> float:
    return 0.0 if box is None else max(box.w, 0.0) * max(box.h, 0.0)


def _overlap_area(a: BoxXYWH, b: tuple[float, float, float, float]) -> float:
    w = min(a.x + a.w, b[0] + b[2]) - max(a.x, b[0])
    h = min(a.y + a.h, b[1] + b[3]) - max(a.y, b[1])
    return max(w, 0.0) * max(h, 0.0)


def _loss_span(visible_fracs: list[float]) -> tuple[int, int]:
    """(first frame with less than VISIBLE_FRAC in view, first frame after it with at least that again)."""
    lost = [f < VISIBLE_FRAC for f in visible_fracs]
    start = lost.index(True) if True in lost else len(lost)
    back_in = [i for i in range(start, len(lost)) if not lost[i]]
    return start, back_in[0] if back_in else len(lost)


class LossEpisode:
    """A seeded clip for re-acquisition, seen from a hovering camera: the target drives in view, is lost and
    comes back, rendered frame by frame on demand.

    `occluder`: it passes behind an opaque patch (a canopy / roof drawn over the image) for `lost_s` (3-5 s).
    `leave_frame`: it drives out of the frame, turns round outside it and drives back in (out for 2-4 s).
    `distractor`: as `occluder`, with a second object of the same kind (another colour, or the same with
    `same_color=True`) in view the whole time, away from the occluder.
    `loss_start` is the first frame with less than VISIBLE_FRAC of the target in view, `loss_end` the first
    frame after it with at least that much again.
    """

    def __init__(self, seed: int, scenario: str, fps: float = 30.0, width_px: int = 640, height_px: int = 360,
                 lost_s: float | None = None, pre_s: float = 1.0, post_s: float = 2.5,
                 kind: str = "car", same_color: bool = False) -> None:
        if scenario not in LOSS_SCENARIOS:
            raise TrackerError(f"scenario must be one of {LOSS_SCENARIOS}; got {scenario!r}")
        if not 1.0 <= fps <= 240.0:
            raise TrackerError(f"fps must be in [1, 240]; got {fps}")
        rng = np.random.default_rng(seed)
        self.scenario, self.fps, self.width_px, self.height_px = scenario, float(fps), width_px, height_px
        self.scene = AerialScene(seed=int(rng.integers(1 << 30)), extent_m=240.0, px_per_m=5.0)
        self.alt_m = float(rng.uniform(35, 50))
        self.pitch_deg = float(rng.uniform(55, 70))
        self.hfov_deg = float(rng.uniform(65, 75))
        self.cam_yaw_deg = float(rng.uniform(0, 360))
        yaw = math.radians(self.cam_yaw_deg)
        back = self.alt_m / math.tan(math.radians(self.pitch_deg))
        self.cam_ne = np.array([rng.uniform(-40, 40), rng.uniform(-40, 40)])
        centre = self.cam_ne + back * np.array([math.cos(yaw), math.sin(yaw)])  # ground point at image centre
        self._rot = camera_rotation(self.cam_yaw_deg, self.pitch_deg)
        self._k = intrinsics(self.hfov_deg, width_px, height_px)
        self._cam = np.array([self.cam_ne[0], self.cam_ne[1], -self.alt_m])
        self._wobble = rng.normal(0, 0.15, (4096, 2))  # pitch / roll jitter of the hovering camera (deg)
        self.kind = kind
        self.occluder: tuple[int, int, int, int] | None = None  # x, y, w, h in pixels
        self.color = random_color_bgr(rng)
        dt = 1.0 / self.fps
        if scenario == "leave_frame":
            lost_s = float(rng.uniform(2.0, 4.0)) if lost_s is None else float(lost_s)
            path = self._leave_frame_path(rng, centre, lost_s, pre_s, post_s, dt)
        else:
            lost_s = float(rng.uniform(3.0, 5.0)) if lost_s is None else float(lost_s)
            path = self._straight_path(rng, centre, lost_s, pre_s, post_s, dt)
        self.lost_s = lost_s
        self._path = path
        if scenario in ("occluder", "distractor"):
            # fully hidden from `first` to `last`; less than half in view from about half a length before
            length_s = KIND_SIZE_M[kind][0] / self._speed_m_s
            first = round((pre_s + length_s / 2) * self.fps)
            last = max(first + round(0.3 * self.fps), round((pre_s + lost_s - length_s / 2) * self.fps))
            boxes = [b for b in (self._project(p) for p in path[first:last + 1]) if b is not None]
            x0 = min(b.x for b in boxes) - 3
            y0 = min(b.y for b in boxes) - 3
            x1 = max(b.x + b.w for b in boxes) + 3
            y1 = max(b.y + b.h for b in boxes) + 3
            self.occluder = (int(x0), int(y0), math.ceil(x1 - x0), math.ceil(y1 - y0))
            tex = self.scene.texture
            size = max(self.occluder[2], self.occluder[3])
            u, v = rng.integers(0, tex.shape[1] - size - 1), rng.integers(0, tex.shape[0] - size - 1)
            self._occluder_img = tex[v:v + self.occluder[3], u:u + self.occluder[2]].copy()
        self.distractor_path: list[tuple[float, float, float]] | None = None
        self.distractor_color = self.color
        if scenario == "distractor":
            while not same_color and sum(abs(a - b) for a, b in zip(self.distractor_color, self.color)) < 120:
                self.distractor_color = random_color_bgr(rng)
            self.distractor_path = self._distractor_path(rng, centre, len(path), dt)
        self.n_frames = len(path)
        self._truth = [self._visible_frac(p) for p in path]
        self.loss_start, self.loss_end = _loss_span(self._truth)

    # -- paths ---------------------------------------------------------------------------------------------
    def _object(self, pose: tuple[float, float, float], color: tuple[int, int, int]) -> SceneObject:
        return SceneObject(self.kind, pose[0], pose[1], pose[2], *KIND_SIZE_M[self.kind], color)

    def _project(self, pose: tuple[float, float, float]) -> BoxXYWH | None:
        """Unclipped box of the object's bounding cuboid (None when behind the camera)."""
        length, width, height = KIND_SIZE_M[self.kind]
        psi = math.radians(pose[2])
        fwd = np.array([math.cos(psi), math.sin(psi), 0.0])
        side = np.array([-math.sin(psi), math.cos(psi), 0.0])
        c = np.array([pose[0], pose[1], 0.0])
        pts = np.array([c + fwd * a * length / 2 + side * b * width / 2 + np.array([0, 0, -z])
                        for a in (-1, 1) for b in (-1, 1) for z in (0.0, height)])
        uv, depth = self.scene.ground_to_pixel(pts, self._cam, self._rot, self._k)
        if np.any(depth < 0.3):
            return None
        (x0, y0), (x1, y1) = uv.min(axis=0), uv.max(axis=0)
        return BoxXYWH(float(x0), float(y0), float(x1 - x0), float(y1 - y0))

    def _in_frame(self, box: BoxXYWH | None, margin_px: float = 0.0) -> bool:
        return box is not None and box.x >= margin_px and box.y >= margin_px and \
            box.x + box.w <= self.width_px - margin_px and box.y + box.h <= self.height_px - margin_px

    def _straight_path(self, rng: np.random.Generator, centre: np.ndarray, lost_s: float, pre_s: float,
                       post_s: float, dt: float) -> list[tuple[float, float, float]]:
        n = round((pre_s + lost_s + post_s) / dt) + 1
        for _ in range(200):
            heading = float(rng.uniform(0, 360))
            speed = max(float(rng.uniform(2.0, 4.0)), KIND_SIZE_M[self.kind][0] / max(lost_s - 0.3, 0.5))
            self._speed_m_s = speed
            d = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
            start = centre + rng.normal(0, 3, 2) - d * speed * (pre_s + lost_s / 2)
            path = [(*(start + d * speed * i * dt), heading) for i in range(n)]
            if self._in_frame(self._project(path[0]), 8) and self._in_frame(self._project(path[-1]), 8):
                return path
        raise TrackerError("could not fit a straight path in view; widen the field of view")

    def _leave_frame_path(self, rng: np.random.Generator, centre: np.ndarray, lost_s: float, pre_s: float,
                          post_s: float, dt: float) -> list[tuple[float, float, float]]:
        # out through a side of the frame, a half-circle turn outside it, and back in on the next lane
        for _ in range(20):
            heading = self.cam_yaw_deg + (90.0 if rng.random() < 0.5 else -90.0) + float(rng.uniform(-30, 30))
            speed = float(rng.uniform(6.0, 9.0))
            turn_sign = 1.0 if rng.random() < 0.5 else -1.0
            d = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
            s_exit = 0.0  # from the image centre's ground point to where the target is wholly out of the frame
            while s_exit < 200 and self._clip(self._project((*(centre + d * s_exit), heading))) is not None:
                s_exit += 0.25
            lead = min(speed * (pre_s + 0.5), s_exit)  # in view for about pre_s before it starts leaving
            start = centre + d * (s_exit - lead)
            extra = lost_s * speed / 2
            for _ in range(8):  # out of view for lost_s: adjust the run past the exit (fixed-point steps)
                path = self._u_turn_path(start, heading, speed, turn_sign, lead + extra, extra + speed * post_s,
                                         dt)
                start_i, end_i = _loss_span([self._visible_frac(p) for p in path])
                out = (end_i - start_i) / self.fps
                if abs(out - lost_s) <= 0.1:
                    return path
                extra = max(0.0, extra + (lost_s - out) * speed / 2)
        raise TrackerError(f"could not plan a {lost_s:.2f} s trip out of the frame")

    @staticmethod
    def _u_turn_path(start: np.ndarray, heading: float, speed: float, turn_sign: float, s_turn: float,
                     return_m: float, dt: float) -> list[tuple[float, float, float]]:
        radius = 3.0
        d = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
        path: list[tuple[float, float, float]] = []
        s_total = s_turn + math.pi * radius + return_m
        side = np.array([-d[1], d[0]]) * turn_sign
        for i in range(int(s_total / (speed * dt)) + 1):
            s = i * speed * dt
            if s <= s_turn:
                p, h = start + d * s, heading
            elif s <= s_turn + math.pi * radius:
                a = (s - s_turn) / radius
                p = start + d * s_turn + side * radius + radius * (d * math.sin(a) - side * math.cos(a))
                h = heading + turn_sign * math.degrees(a)
            else:
                p, h = start + d * s_turn + side * 2 * radius - d * (s - s_turn - math.pi * radius), heading + 180
            path.append((float(p[0]), float(p[1]), float(h % 360)))
        return path

    def _distractor_path(self, rng: np.random.Generator, centre: np.ndarray, n: int,
                         dt: float) -> list[tuple[float, float, float]]:
        ox, oy, ow, oh = self.occluder  # type: ignore[misc]
        for _ in range(400):
            heading = float(rng.uniform(0, 360))
            speed = float(rng.uniform(0.0, 2.0))
            d = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
            start = centre + rng.uniform(-25, 25, 2)
            path = [(*(start + d * speed * i * dt), heading) for i in range(n)]
            boxes = [self._project(path[0]), self._project(path[-1])]
            if all(self._in_frame(b, 8) and _overlap_area(b, (ox - 10, oy - 10, ow + 20, oh + 20)) == 0
                   for b in boxes):
                return path
        raise TrackerError("could not place the distractor in view away from the occluder")

    def _clip(self, box: BoxXYWH | None) -> BoxXYWH | None:
        if box is None:
            return None
        x0, y0 = max(box.x, 0.0), max(box.y, 0.0)
        x1, y1 = min(box.x + box.w, float(self.width_px)), min(box.y + box.h, float(self.height_px))
        return BoxXYWH(x0, y0, x1 - x0, y1 - y0) if x1 - x0 >= 1 and y1 - y0 >= 1 else None

    def _visible_frac(self, pose: tuple[float, float, float]) -> float:
        full = self._project(pose)
        inside = self._clip(full)
        if inside is None or _box_area(full) <= 0:
            return 0.0
        hidden = _overlap_area(inside, self.occluder) if self.occluder is not None else 0.0
        return (_box_area(inside) - hidden) / _box_area(full)

    # -- frames --------------------------------------------------------------------------------------------
    def frame(self, i: int) -> EpisodeFrame:
        """Render frame i (0-based) with its ground truth."""
        if not 0 <= i < self.n_frames:
            raise TrackerError(f"frame index must be in [0, {self.n_frames}); got {i}")
        objects = [self._object(self._path[i], self.color)]
        if self.distractor_path is not None:
            objects.append(self._object(self.distractor_path[i], self.distractor_color))
        dp, dr = self._wobble[i % len(self._wobble)]
        img, boxes = self.scene.render(objects, self.cam_ne[0], self.cam_ne[1], self.alt_m, self.cam_yaw_deg,
                                       self.pitch_deg + dp, self.hfov_deg, self.width_px, self.height_px,
                                       cam_roll_deg=dr)
        if self.occluder is not None:
            x, y, w, h = self.occluder
            xa, ya = max(x, 0), max(y, 0)
            xb, yb = min(x + w, self.width_px), min(y + h, self.height_px)
            if xb > xa and yb > ya:
                img[ya:yb, xa:xb] = self._occluder_img[ya - y:yb - y, xa - x:xb - x]
        distractor = boxes[1] if len(boxes) > 1 else None
        if distractor is not None and self.occluder is not None and \
                _overlap_area(distractor, self.occluder) > 0.5 * _box_area(distractor):
            distractor = None
        return EpisodeFrame(img, boxes[0], self._truth[i], distractor)

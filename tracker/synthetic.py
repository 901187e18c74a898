"""Procedural aerial scenes: a seeded ground ortho-texture seen through a pinhole camera, with 3-D-ish objects.

Used by the demo (the simulated camera view), by the training pair generator and by `synthetic_sequence`,
the small seeded benchmark of moving targets. Coordinates are NED metres (north, east, down), the ground at
down = 0, yaw 0 = north and clockwise positive; the camera's optical axis is `cam_pitch_down_deg` below the
horizon. Knows nothing of drones: a camera pose is just numbers.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from tracker.types import BoxXYWH, TrackerError

log = logging.getLogger(__name__)

OBJECT_KINDS = ("car", "person", "truck")

# nominal footprint/height (m) per kind; callers may pass any size
KIND_SIZE_M: dict[str, tuple[float, float, float]] = {
    "car": (4.5, 1.8, 1.5),
    "person": (0.5, 0.45, 1.75),
    "truck": (9.0, 2.5, 3.4),
}

_SKY_TOP_BGR = np.array([215.0, 160.0, 110.0], np.float32)
_HAZE_BGR = np.array([225.0, 215.0, 205.0], np.float32)
_SUN_DIR_NED = np.array([0.45, 0.35, 0.82])  # direction *towards* the sun's shadow (down component > 0)


@dataclass(frozen=True)
class SceneObject:
    """One object standing on the ground: a box-ish car, person or truck."""

    kind: str  # "car" | "person" | "truck"
    north_m: float  # centre of the footprint
    east_m: float
    heading_deg: float  # direction the object's front points, 0 = north, clockwise
    length_m: float
    width_m: float
    height_m: float
    color_bgr: tuple[int, int, int]


def make_object(kind: str, north_m: float, east_m: float, heading_deg: float,
                color_bgr: tuple[int, int, int], scale: float = 1.0) -> SceneObject:
    """A SceneObject of a kind's nominal size (times `scale`)."""
    if kind not in KIND_SIZE_M:
        raise TrackerError(f"object kind must be one of {OBJECT_KINDS}; got {kind!r}")
    length, width, height = (v * scale for v in KIND_SIZE_M[kind])
    return SceneObject(kind, float(north_m), float(east_m), float(heading_deg), length, width, height,
                       tuple(int(c) for c in color_bgr))


def random_color_bgr(rng: np.random.Generator) -> tuple[int, int, int]:
    """A plausible vehicle/clothing colour: mostly saturated or neutral paints."""
    palette = [(240, 240, 240), (30, 30, 30), (40, 40, 200), (180, 60, 30), (60, 160, 230), (150, 150, 150),
               (30, 120, 40), (20, 200, 240), (120, 40, 120), (200, 200, 60), (60, 60, 120)]
    base = np.array(palette[int(rng.integers(len(palette)))], np.float64)
    base += rng.normal(0, 18, 3)
    return tuple(int(v) for v in np.clip(base, 0, 255))


# ----------------------------------------------------------------------------------------------- texture


def _value_noise(rng: np.random.Generator, size_px: int, cells: int) -> np.ndarray:
    """Smooth noise in [-1, 1] at `size_px`, with about `cells` features across."""
    small = rng.uniform(-1.0, 1.0, (cells + 1, cells + 1)).astype(np.float32)
    return cv2.resize(small, (size_px, size_px), interpolation=cv2.INTER_CUBIC)


def _ground_texture(seed: int, extent_m: float, px_per_m: float) -> np.ndarray:
    """The ortho image (BGR uint8), north up, east right, the scene centre in the middle."""
    rng = np.random.default_rng(seed)
    size = round(extent_m * px_per_m)
    if size < 16 or size > 8192:
        raise TrackerError(f"extent_m*px_per_m must give 16..8192 texture pixels; got {size}")
    # fields: a warped Voronoi partition computed at 1/8 resolution
    low = max(size // 8, 8)
    n_fields = int(rng.integers(25, 60))
    seeds = rng.uniform(0, low, (n_fields, 2)).astype(np.float32)
    yy, xx = np.mgrid[0:low, 0:low].astype(np.float32)
    warp = 0.06 * low
    xx_w = xx + warp * _value_noise(rng, low, 6)
    yy_w = yy + warp * _value_noise(rng, low, 6)
    d2 = (xx_w[..., None] - seeds[:, 0]) ** 2 + (yy_w[..., None] - seeds[:, 1]) ** 2
    labels_low = np.argmin(d2, axis=2).astype(np.int32)
    labels = cv2.resize(labels_low, (size, size), interpolation=cv2.INTER_NEAREST)
    field_palette = np.array([(60, 120, 70), (50, 140, 90), (80, 150, 120), (70, 110, 130), (90, 160, 170),
                              (60, 100, 100), (100, 140, 150), (40, 100, 60), (110, 170, 190), (70, 130, 110)],
                             np.float32)
    colors = field_palette[rng.integers(len(field_palette), size=n_fields)] + rng.normal(0, 12, (n_fields, 3))
    img = colors[labels].astype(np.float32)
    # crop rows: a few stripe orientations; each field picks one (or none)
    yy_f, xx_f = np.mgrid[0:size, 0:size].astype(np.float32)
    stripe_choice = rng.integers(0, 4, size=n_fields)  # 0 = none
    stripes = np.zeros((size, size), np.float32)
    for k in (1, 2, 3):
        angle = rng.uniform(0, math.pi)
        period_px = rng.uniform(1.5, 4.0) * px_per_m
        wave = np.sin((xx_f * math.cos(angle) + yy_f * math.sin(angle)) * (2 * math.pi / period_px))
        mask = (stripe_choice == k)[labels]
        stripes[mask] = wave[mask]
    del xx_f, yy_f
    img += 9.0 * stripes[..., None]
    # field edges (hedges / tracks): darken where the label changes
    edges = cv2.morphologyEx(labels.astype(np.float32), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    edges = cv2.dilate(edges.astype(np.uint8), np.ones((max(2, int(px_per_m * 0.6)),) * 2, np.uint8)) > 0
    img[edges] *= 0.7
    # multi-octave texture noise (brightness) so no patch is flat
    noise = np.zeros((size, size), np.float32)
    for cells, amp in ((8, 14.0), (40, 9.0), (200, 6.0), (size // 3, 5.0)):
        noise += amp * _value_noise(rng, size, max(cells, 2))
    img += noise[..., None]
    img += rng.normal(0, 4.0, (size, size, 1)).astype(np.float32)
    img = np.clip(img, 0, 255).astype(np.uint8)
    _draw_roads(img, rng, size, px_per_m)
    _draw_buildings(img, rng, size, px_per_m)
    _draw_trees(img, rng, size, px_per_m)
    return img


def _draw_roads(img: np.ndarray, rng: np.random.Generator, size: int, px_per_m: float) -> None:
    n_roads = int(rng.integers(3, 7))
    for i in range(n_roads):
        # roads run through the central area so the demo's targets have somewhere to drive
        p = rng.uniform(0.3 * size, 0.7 * size, 2) if i < 2 else rng.uniform(0, size, 2)
        angle = rng.uniform(0, math.pi)
        d = np.array([math.cos(angle), math.sin(angle)]) * size * 1.5
        a, b = (p - d).astype(int), (p + d).astype(int)
        width_px = max(2, int(rng.uniform(6.0, 10.0) * px_per_m))
        gray = int(rng.integers(70, 115))
        cv2.line(img, tuple(int(v) for v in a), tuple(int(v) for v in b), (gray, gray, gray + 4), width_px,
                 cv2.LINE_AA)
        # kerbs and a dashed centre line
        unit = (b - a) / max(np.linalg.norm(b - a), 1.0)
        normal = np.array([-unit[1], unit[0]])
        for side in (-1, 1):
            off = (normal * side * width_px / 2).astype(int)
            cv2.line(img, tuple(int(v) for v in a + off), tuple(int(v) for v in b + off), (150, 150, 150),
                     max(1, int(px_per_m * 0.25)), cv2.LINE_AA)
        dash_px, total = 3.0 * px_per_m, np.linalg.norm(b - a)
        for s in np.arange(0, total, 2 * dash_px):
            q0, q1 = a + unit * s, a + unit * (s + dash_px)
            cv2.line(img, tuple(int(v) for v in q0), tuple(int(v) for v in q1), (225, 225, 225),
                     max(1, int(px_per_m * 0.2)))


def _draw_buildings(img: np.ndarray, rng: np.random.Generator, size: int, px_per_m: float) -> None:
    for _ in range(int(rng.integers(15, 45))):
        c = rng.uniform(0, size, 2)
        w, h = rng.uniform(8, 25, 2) * px_per_m
        angle = rng.uniform(0, 180)
        roof = tuple(int(v) for v in np.clip(rng.choice([(70, 70, 160), (90, 90, 90), (130, 130, 140),
                                                         (60, 80, 120)]) + rng.normal(0, 10, 3), 0, 255))
        rect = ((float(c[0] + 0.3 * w), float(c[1] + 0.3 * h)), (float(w), float(h)), float(angle))
        shadow = cv2.boxPoints(rect).astype(np.int32)
        cv2.fillPoly(img, [shadow], (35, 45, 40))
        pts = cv2.boxPoints(((float(c[0]), float(c[1])), (float(w), float(h)), float(angle))).astype(np.int32)
        cv2.fillPoly(img, [pts], roof)
        mid = pts.mean(axis=0).astype(int)
        cv2.line(img, tuple(int(v) for v in (pts[0] + pts[1]) // 2), tuple(int(v) for v in (pts[2] + pts[3]) // 2),
                 tuple(int(v * 0.8) for v in roof), max(1, int(px_per_m * 0.4)))
        del mid


def _draw_trees(img: np.ndarray, rng: np.random.Generator, size: int, px_per_m: float) -> None:
    for _ in range(int(rng.integers(20, 60))):  # clusters
        c = rng.uniform(0, size, 2)
        spread = rng.uniform(5, 30) * px_per_m
        for _ in range(int(rng.integers(3, 25))):
            p = c + rng.normal(0, spread, 2)
            r = max(2, int(rng.uniform(1.5, 4.0) * px_per_m))
            g = rng.uniform(0.6, 1.1)
            cv2.circle(img, (int(p[0] + 0.5 * r), int(p[1] + 0.5 * r)), r, (25, 40, 30), -1, cv2.LINE_AA)
            cv2.circle(img, (int(p[0]), int(p[1])), r, (int(40 * g), int(95 * g), int(50 * g)), -1, cv2.LINE_AA)
            cv2.circle(img, (int(p[0] - r * 0.3), int(p[1] - r * 0.3)), max(1, r // 3),
                       (int(60 * g), int(130 * g), int(80 * g)), -1, cv2.LINE_AA)


# ------------------------------------------------------------------------------------------------ camera


def camera_rotation(cam_yaw_deg: float, cam_pitch_down_deg: float, cam_roll_deg: float = 0.0) -> np.ndarray:
    """Rows are the camera's x (right), y (down in the image) and z (optical axis) in NED."""
    yaw, pitch, roll = (math.radians(v) for v in (cam_yaw_deg, cam_pitch_down_deg, cam_roll_deg))
    forward = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    right = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    down = np.cross(forward, right)
    cr, sr = math.cos(roll), math.sin(roll)
    x_axis = cr * right + sr * down
    y_axis = -sr * right + cr * down
    return np.stack([x_axis, y_axis, forward])


def intrinsics(hfov_deg: float, width_px: int, height_px: int) -> np.ndarray:
    """Pinhole K with square pixels and the principal point at the image centre."""
    if not 1.0 <= hfov_deg <= 170.0:
        raise TrackerError(f"hfov_deg must be in [1, 170]; got {hfov_deg}")
    f = (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, width_px / 2.0], [0.0, f, height_px / 2.0], [0.0, 0.0, 1.0]])


# parts of each kind: (front offset, length frac, width frac, z0 frac, z1 frac, colour role)
_PARTS = {
    "car": [(0.0, 1.0, 1.0, 0.0, 0.55, "body"), (-0.08, 0.5, 0.88, 0.55, 1.0, "cabin")],
    "truck": [(0.38, 0.22, 1.0, 0.0, 0.8, "cab"), (-0.12, 0.74, 1.0, 0.0, 1.0, "body")],
    "person": [(0.0, 1.0, 1.0, 0.0, 0.82, "body"), (0.0, 0.55, 0.5, 0.82, 1.0, "head")],
}


# a part's footprint corners (front/back, right/left) and its faces, as indices into its 8 corners
_FOOT_FWD = np.array([1.0, 1.0, -1.0, -1.0])[:, None]
_FOOT_SIDE = np.array([1.0, -1.0, -1.0, 1.0])[:, None]
_SIDE_FACES = np.array([[i, (i + 1) % 4, (i + 1) % 4 + 4, i + 4] for i in range(4)])
_TOP_FACE = np.array([4, 5, 6, 7])
_SUN_GROUND = -_SUN_DIR_NED[:3] * [1, 1, 0]  # the sunlight's ground-plane direction (face shading)


def _part_color(role: str, color: np.ndarray) -> np.ndarray:
    if role == "cabin":
        return color * 0.45 + np.array([40.0, 30.0, 20.0])
    if role == "head":
        return np.array([90.0, 130.0, 190.0])
    if role == "cab":
        return np.clip(color[::-1] * 0.8 + 40.0, 0, 255)
    return color


def _unit_rays(k: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """Unit viewing rays (camera frame) on a coarse grid, every 4 px: the haze is smooth, so it is computed there
    and upsampled."""
    step = 4
    gw, gh = width_px // step + 1, height_px // step + 1
    gx, gy = np.meshgrid(np.linspace(0, width_px, gw), np.linspace(0, height_px, gh))
    rays_cam = np.stack([gx, gy, np.ones_like(gx)], axis=-1) @ np.linalg.inv(k).T
    return rays_cam / np.linalg.norm(rays_cam, axis=-1, keepdims=True)


def _ray_down_and_sky(unit_rays: np.ndarray, rot: np.ndarray, plain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel: the down component of the unit viewing ray (float32; > 0 below the horizon) and the colour the
    haze blends towards (uint8 BGR: `plain`, the haze, where all is ground; the sky's gradient above the horizon)."""
    height_px, width_px = plain.shape[:2]
    down_coarse = (unit_rays @ rot[:, 2]).astype(np.float32)  # a ray's NED down component: camera -> NED
    down = cv2.resize(down_coarse, (width_px, height_px), interpolation=cv2.INTER_LINEAR)
    if down_coarse.min() > 1e-3:  # all ground (a bilinear upsampling stays within its samples' range)
        return down, plain
    sky = down <= 1e-3
    colour = plain.copy()
    up = np.clip(-down[sky] * 3.0, 0.0, 1.0)[:, None]
    colour[sky] = np.clip(_HAZE_BGR * (1 - up) + _SKY_TOP_BGR * up, 0, 255).astype(np.uint8)
    return down, colour


class AerialScene:
    """A seeded procedural ground (fields, roads, buildings, trees) and a renderer for a camera looking at it."""

    def __init__(self, seed: int, extent_m: float = 400.0, px_per_m: float = 8.0) -> None:
        if extent_m <= 0 or px_per_m <= 0:
            raise TrackerError(f"extent_m and px_per_m must be > 0; got {extent_m}, {px_per_m}")
        self.seed = int(seed)
        self.extent_m = float(extent_m)
        self.px_per_m = float(px_per_m)
        self.texture = _ground_texture(self.seed, self.extent_m, self.px_per_m)
        self._pyramid = [self.texture]
        # texture (u, v, 1) -> ground (north, east, 1)
        half = self.extent_m / 2.0
        inv = 1.0 / self.px_per_m
        self._tex_to_ground = np.array([[0.0, -inv, half], [inv, 0.0, -half], [0.0, 0.0, 1.0]])
        # the haze's per-pixel weights of the last view (see _haze_weights): one renderer per scene
        self._haze_lens_key: tuple | None = None
        self._haze_view_key: bytes | None = None
        self._haze_alt_m: float | None = None
        self._haze_rays = self._haze_plain = self._haze_down = np.zeros(0, np.float32)
        self._haze_fog = self._haze_clear = self._haze_colour = self._haze_down

    def _level(self, k: int) -> np.ndarray:
        while len(self._pyramid) <= k:
            self._pyramid.append(cv2.pyrDown(self._pyramid[-1]))
        return self._pyramid[k]

    def ground_to_pixel(self, points_ned: np.ndarray, cam_ned: np.ndarray, rot: np.ndarray,
                        k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project Nx3 NED points; returns (Nx2 pixels, N depths along the optical axis)."""
        pc = (points_ned - cam_ned) @ rot.T
        depth = pc[:, 2]
        safe = np.where(np.abs(depth) < 1e-6, 1e-6, depth)
        uv = (pc @ k.T)[:, :2] / safe[:, None]
        return uv, depth

    def render(self, objects: list[SceneObject] | tuple[SceneObject, ...], cam_north_m: float,
               cam_east_m: float, cam_alt_m: float, cam_yaw_deg: float, cam_pitch_down_deg: float,
               hfov_deg: float, width_px: int, height_px: int,
               cam_roll_deg: float = 0.0) -> tuple[np.ndarray, list[BoxXYWH | None]]:
        """Perspective view (HxWx3 uint8 BGR) and the tight pixel box of each object (None if not visible)."""
        if cam_alt_m <= 0.1:
            raise TrackerError(f"cam_alt_m must be > 0.1 m; got {cam_alt_m}")
        if width_px < 8 or height_px < 8:
            raise TrackerError(f"image must be at least 8x8 px; got {width_px}x{height_px}")
        rot = camera_rotation(cam_yaw_deg, cam_pitch_down_deg, cam_roll_deg)
        k = intrinsics(hfov_deg, width_px, height_px)
        cam = np.array([cam_north_m, cam_east_m, -cam_alt_m])
        # ground plane (down = 0) -> pixel homography: pc = R[:,0] n + R[:,1] e - R c
        h_ground = k @ np.column_stack([rot[:, 0], rot[:, 1], -rot @ cam])
        # texture level by the ground sampling distance at the image centre (a cheap mipmap)
        pitch = math.radians(max(cam_pitch_down_deg, 1.0))
        centre_range_m = cam_alt_m / math.sin(pitch)
        texels_per_px = self.px_per_m * centre_range_m / k[0, 0]
        level = int(min(max(math.floor(math.log2(max(texels_per_px, 1e-6))), 0), 4))
        tex = self._level(level)
        scale_back = np.diag([2.0 ** level, 2.0 ** level, 1.0])
        h_tex = h_ground @ self._tex_to_ground @ scale_back
        image = cv2.warpPerspective(tex, h_tex, (width_px, height_px), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=(95, 120, 105))
        image = self._sky_and_haze(image, rot, k, cam_alt_m, width_px, height_px)
        boxes = self._draw_objects(image, objects, cam, rot, k)
        return image, boxes

    def _sky_and_haze(self, image: np.ndarray, rot: np.ndarray, k: np.ndarray, alt_m: float,
                      width_px: int, height_px: int) -> np.ndarray:
        """`image` seen through the haze, the sky above the horizon: one uint8 blend with per-pixel weights."""
        haze_w, image_w, colour = self._haze_weights(rot, k, alt_m, width_px, height_px)
        return cv2.blendLinear(image, colour, image_w, haze_w)

    def _haze_weights(self, rot: np.ndarray, k: np.ndarray, alt_m: float, width_px: int,
                      height_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(fog weight, 1 - fog weight, haze or sky colour) per pixel, cached: they depend on the ray's angle
        below the horizon (yaw leaves it alone, so a gimbal-stabilised camera reuses them) and the altitude."""
        # a ray's down component is rays_cam . rot[:, 2]: rot's third column and K decide the whole map
        lens_key = (width_px, height_px, k.tobytes())
        if self._haze_lens_key != lens_key:
            self._haze_lens_key, self._haze_view_key = lens_key, None
            self._haze_rays = _unit_rays(k, width_px, height_px)
            self._haze_plain = np.empty((height_px, width_px, 3), np.uint8)
            self._haze_plain[:] = _HAZE_BGR.astype(np.uint8)
        view_key = np.round(rot[:, 2], 9).tobytes()
        if self._haze_view_key != view_key:
            self._haze_view_key, self._haze_alt_m = view_key, None
            self._haze_down, self._haze_colour = _ray_down_and_sky(self._haze_rays, rot, self._haze_plain)
        alt_m = round(alt_m, 2)  # to the centimetre: the fog changes < 0.02 grey levels, a hovering camera reuses it
        if self._haze_alt_m != alt_m:
            down = self._haze_down
            fog = (1.0 - np.exp(-(alt_m / np.maximum(down, 1e-3)) / 900.0)).astype(np.float32)
            if self._haze_colour is not self._haze_plain:  # the sky: its own colour, nothing of the ground
                fog[down <= 1e-3] = 1.0
            self._haze_alt_m, self._haze_fog, self._haze_clear = alt_m, fog, 1.0 - fog
        return self._haze_fog, self._haze_clear, self._haze_colour

    def _draw_objects(self, image: np.ndarray, objects, cam: np.ndarray, rot: np.ndarray,
                      k: np.ndarray) -> list[BoxXYWH | None]:
        h_img, w_img = image.shape[:2]
        boxes: list[BoxXYWH | None] = [None] * len(objects)
        order = sorted(range(len(objects)), key=lambda i: -math.hypot(objects[i].north_m - cam[0],
                                                                      objects[i].east_m - cam[1]))
        for i in order:
            obj = objects[i]
            if obj.kind not in _PARTS:
                raise TrackerError(f"object kind must be one of {OBJECT_KINDS}; got {obj.kind!r}")
            psi = math.radians(obj.heading_deg)
            fwd = np.array([math.cos(psi), math.sin(psi), 0.0])
            side = np.array([-math.sin(psi), math.cos(psi), 0.0])
            centre = np.array([obj.north_m, obj.east_m, 0.0])
            color = np.array(obj.color_bgr, np.float64)
            all_uv = []
            visible = True
            parts = []
            for off, lf, wf, z0, z1, role in _PARTS[obj.kind]:
                c = centre + fwd * off * obj.length_m
                hl, hw = lf * obj.length_m / 2, wf * obj.width_m / 2
                foot = c + fwd * _FOOT_FWD * hl + side * _FOOT_SIDE * hw  # the 4 footprint corners
                pts = np.concatenate([foot + np.array([0, 0, -z0 * obj.height_m]),
                                      foot + np.array([0, 0, -z1 * obj.height_m])])  # bottom 4, top 4
                uv, depth = self.ground_to_pixel(pts, cam, rot, k)
                if np.any(depth < 0.3):
                    visible = False
                    break
                all_uv.append(uv)
                parts.append((pts, uv, role))
            if not visible:
                continue
            uv_all = np.concatenate(all_uv)
            x0, y0 = uv_all.min(axis=0)
            x1, y1 = uv_all.max(axis=0)
            if x1 < 0 or y1 < 0 or x0 >= w_img or y0 >= h_img:
                continue
            # shadow: the footprint pushed along the sun direction, darkened in place
            shadow_pts = [p + _SUN_DIR_NED / _SUN_DIR_NED[2] * obj.height_m * 0.7 * np.array([1, 1, 0])
                          for p in parts[0][0][:4]]
            suv, sdepth = self.ground_to_pixel(np.array(parts[0][0][:4] + shadow_pts) * [1, 1, 0], cam, rot, k)
            if np.all(sdepth > 0.3):
                hull = cv2.convexHull(suv.astype(np.float32)).astype(np.int32)
                self._darken(image, hull, 0.55)
            for pts, uv, role in parts:
                pc = _part_color(role, color)
                self._draw_box(image, pts, uv, cam, pc)
            cx0, cy0 = max(float(x0), 0.0), max(float(y0), 0.0)
            cx1, cy1 = min(float(x1), float(w_img)), min(float(y1), float(h_img))
            if cx1 - cx0 >= 1.0 and cy1 - cy0 >= 1.0:
                boxes[i] = BoxXYWH(cx0, cy0, cx1 - cx0, cy1 - cy0)
        return boxes

    @staticmethod
    def _darken(image: np.ndarray, poly: np.ndarray, factor: float) -> None:
        h, w = image.shape[:2]
        x, y, bw, bh = cv2.boundingRect(poly)
        xa, ya, xb, yb = max(x, 0), max(y, 0), min(x + bw, w), min(y + bh, h)
        if xb <= xa or yb <= ya:
            return
        mask = np.zeros((yb - ya, xb - xa), np.uint8)
        cv2.fillPoly(mask, [poly - np.array([xa, ya])], 1)
        roi = image[ya:yb, xa:xb]
        roi[mask > 0] = (roi[mask > 0] * factor).astype(np.uint8)

    @staticmethod
    def _draw_box(image: np.ndarray, pts: np.ndarray, uv: np.ndarray, cam: np.ndarray, color: np.ndarray) -> None:
        # faces: 4 sides (bottom i, i+1, top i+1, i) and the top; back-face culled against the camera
        centre = pts.mean(axis=0)
        face_c = pts[_SIDE_FACES].mean(axis=1)
        normals = face_c - centre
        normals[:, 2] = 0.0
        facing = np.sum(normals * (cam - face_c), axis=1) > 0
        unit = normals / (np.sqrt(np.sum(normals * normals, axis=1)) + 1e-9)[:, None]
        shades = 0.55 + 0.35 * np.maximum(np.sum(unit * _SUN_GROUND, axis=1), 0.0)
        faces = [(_SIDE_FACES[i], float(shades[i])) for i in np.flatnonzero(facing)]
        if cam[2] < pts[4:].mean(axis=0)[2]:  # camera above the top face
            faces.append((_TOP_FACE, 1.0))
        polys = np.round(uv).astype(np.int32)
        for idx, shade in faces:
            col = tuple(int(v) for v in np.clip(color * shade, 0, 255))
            cv2.fillConvexPoly(image, polys[idx], col, cv2.LINE_AA)


# ---------------------------------------------------------------------------------------------- sequences


def _road_heading(rng: np.random.Generator) -> float:
    return float(rng.uniform(0, 360))


def synthetic_sequence(seed: int, n_frames: int, width_px: int = 640, height_px: int = 360,
                       kind: str | None = None, fps: float = 10.0) -> tuple[list[np.ndarray], np.ndarray]:
    """A seeded clip of a moving target seen from a following drone, with same-kind distractors.

    Returns (frames: list of HxWx3 uint8 BGR, gt: float array [n_frames, 4] of x, y, w, h in pixels). The
    camera follows the target with lag and its own wobble, so the target drifts in the frame but stays in view.
    """
    if n_frames < 1:
        raise TrackerError(f"n_frames must be >= 1; got {n_frames}")
    rng = np.random.default_rng(seed)
    scene = AerialScene(seed=int(rng.integers(1 << 30)), extent_m=300.0, px_per_m=6.0)
    kind = kind or str(rng.choice(["car", "car", "person", "truck"]))
    speed_m_s = {"car": rng.uniform(4, 10), "truck": rng.uniform(3, 7), "person": rng.uniform(1, 2.5)}[kind]
    heading = _road_heading(rng)
    turn_rate = rng.uniform(-12, 12)
    pos = np.array([rng.uniform(-30, 30), rng.uniform(-30, 30)])
    target_color = random_color_bgr(rng)
    distractors = []
    for _ in range(int(rng.integers(1, 4))):
        d_off = rng.normal(0, 8 if kind == "person" else 15, 2)
        distractors.append([pos + d_off, heading + rng.normal(0, 20), speed_m_s * rng.uniform(0.6, 1.2),
                            random_color_bgr(rng) if rng.random() < 0.6 else target_color])
    alt = rng.uniform(15, 35) if kind == "person" else rng.uniform(20, 60)
    pitch = rng.uniform(35, 75)
    hfov = rng.uniform(60, 85)
    follow = rng.uniform(0.15, 0.4)  # camera lag factor per frame
    dt = 1.0 / fps
    back = alt / math.tan(math.radians(pitch))
    cam_yaw = heading
    cam_ne = pos - back * np.array([math.cos(math.radians(cam_yaw)), math.sin(math.radians(cam_yaw))])
    frames: list[np.ndarray] = []
    gt = np.zeros((n_frames, 4))
    last_box = None
    for f in range(n_frames):
        heading += turn_rate * dt + rng.normal(0, 2)
        if rng.random() < 0.02:
            turn_rate = rng.uniform(-15, 15)
        h_rad = math.radians(heading)
        pos = pos + speed_m_s * dt * np.array([math.cos(h_rad), math.sin(h_rad)])
        objects = [SceneObject(kind, pos[0], pos[1], heading, *KIND_SIZE_M[kind], target_color)]
        for d in distractors:
            d[1] += rng.normal(0, 3)
            d[0] = d[0] + d[2] * dt * np.array([math.cos(math.radians(d[1])), math.sin(math.radians(d[1]))])
            objects.append(SceneObject(kind, d[0][0], d[0][1], d[1], *KIND_SIZE_M[kind], d[3]))
        # follow: yaw towards the target, stay `back` metres behind it, with lag and wobble
        to_t = pos - cam_ne
        want_yaw = math.degrees(math.atan2(to_t[1], to_t[0]))
        cam_yaw += follow * (((want_yaw - cam_yaw + 180) % 360) - 180) + rng.normal(0, 0.6)
        want_ne = pos - back * np.array([math.cos(math.radians(cam_yaw)), math.sin(math.radians(cam_yaw))])
        cam_ne = cam_ne + follow * (want_ne - cam_ne)
        img, boxes = scene.render(objects, cam_ne[0], cam_ne[1], alt, cam_yaw, pitch + rng.normal(0, 0.7),
                                  hfov, width_px, height_px, cam_roll_deg=rng.normal(0, 1.0))
        box = boxes[0] if boxes[0] is not None else last_box
        if box is None:
            box = BoxXYWH(width_px / 2 - 5, height_px / 2 - 5, 10, 10)
        last_box = box
        frames.append(img)
        gt[f] = box.as_tuple()
    return frames, gt

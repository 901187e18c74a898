"""Training pairs: dataset readers (pysot crop511 json, GOT-10k raw, OTB folders, video corpus, synthetic) mixed by weight.

Every pair is a pure function of (seed, epoch, index): a `PairDataset` item draws its source, frames and
augmentation from an rng seeded with those three numbers, so any sampler order, worker count or resume point
gives the same pairs. Unreadable images are skipped (a replacement pair is drawn) and counted.
"""
from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import torch

from tracker.corpus import cached_corpus
from tracker.synthetic import KIND_SIZE_M, AerialScene, SceneObject, random_color_bgr
from tracker.train.augmentation import (
    EXEMPLAR_SIZE_PX,
    SEARCH_AUG,
    SEARCH_SIZE_PX,
    TEMPLATE_AUG,
    AugmentParams,
    augmented_crop,
    context_size,
)
from tracker.train.labels import background_labels, build_labels
from tracker.types import DatasetError, TrackerError

log = logging.getLogger(__name__)

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp")




class CorruptImage(TrackerError):
    """An image file could not be decoded."""


@dataclass(frozen=True)
class Frame:
    """One annotated frame of a track: an image file and the target box (x, y, w, h) in its pixels."""

    path: Path
    box_xywh: tuple[float, float, float, float]


@dataclass
class Track:
    """Frames of one target, in temporal order."""

    name: str
    frames: list[Frame] = field(default_factory=list)


class PairSource(Protocol):
    """Anything that yields (template image, box, search image, box) pairs."""

    name: str

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, tuple, np.ndarray, tuple]: ...

    def sample_frame(self, rng: np.random.Generator) -> tuple[np.ndarray, tuple]: ...


def read_image(path: Path) -> np.ndarray:
    """Decode an image to BGR uint8; CorruptImage if that fails."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        raise CorruptImage(f"cannot decode image: {path}")
    return img


def parse_box_line(line: str, path: Path, lineno: int) -> tuple[float, float, float, float] | None:
    """x,y,w,h from one GT line (comma/tab/space separated); None for NaN (absent target)."""
    parts = [p for p in re.split(r"[,\s;]+", line.strip()) if p]
    if len(parts) != 4:
        raise DatasetError(f"{path}:{lineno}: expected 4 numbers x,y,w,h, got {len(parts)}: {line.strip()!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError as exc:
        raise DatasetError(f"{path}:{lineno}: not a number in {line.strip()!r}") from exc
    if any(math.isnan(v) for v in values):
        return None
    return values  # type: ignore[return-value]


class TrackSource:
    """Pairs from annotated tracks: template frame uniform, search within +-frame_range (sorted index)."""

    def __init__(self, name: str, tracks: list[Track], frame_range: int, min_box_px: float,
                 cache_bytes: int = 0) -> None:
        self.name = name
        self.cache_bytes = int(cache_bytes)  # decoded images kept in memory, up to this many bytes
        self._cache: dict[Path, np.ndarray] = {}
        self._cached_bytes = 0
        self.frame_range = int(frame_range)
        self.tracks = []
        n_small = 0
        for t in tracks:
            kept = [f for f in t.frames if min(f.box_xywh[2], f.box_xywh[3]) >= min_box_px]
            n_small += len(t.frames) - len(kept)
            if len(kept) >= 1:
                self.tracks.append(Track(t.name, kept))
        if not self.tracks:
            raise DatasetError(f"dataset {name!r} has no usable frames (boxes >= {min_box_px} px)")
        self.n_frames = sum(len(t.frames) for t in self.tracks)
        log.info("dataset %s: %d tracks, %d frames (%d skipped below %.1f px)", name, len(self.tracks),
                 self.n_frames, n_small, min_box_px)

    def __len__(self) -> int:
        return len(self.tracks)

    def _load(self, frame: Frame) -> tuple[np.ndarray, tuple]:
        cached = self._cache.get(frame.path)
        if cached is not None:
            return cached, frame.box_xywh
        try:
            img = read_image(frame.path)
            if self._cached_bytes + img.nbytes <= self.cache_bytes:
                self._cache[frame.path] = img
                self._cached_bytes += img.nbytes
            return img, frame.box_xywh
        except CorruptImage:
            self._drop(frame)
            raise

    def _drop(self, frame: Frame) -> None:
        # a corrupt file is not drawn again (in this process); the caller draws a replacement pair
        for t in self.tracks:
            if frame in t.frames:
                t.frames.remove(frame)
        self.tracks = [t for t in self.tracks if t.frames]
        if not self.tracks:
            raise DatasetError(f"dataset {self.name!r}: every image is corrupt or unreadable")

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, tuple, np.ndarray, tuple]:
        track = self.tracks[int(rng.integers(len(self.tracks)))]
        i = int(rng.integers(len(track.frames)))
        lo, hi = max(i - self.frame_range, 0), min(i + self.frame_range, len(track.frames) - 1)
        j = int(rng.integers(lo, hi + 1))
        zi, zb = self._load(track.frames[i])
        xi, xb = self._load(track.frames[j])
        return zi, zb, xi, xb

    def sample_frame(self, rng: np.random.Generator) -> tuple[np.ndarray, tuple]:
        track = self.tracks[int(rng.integers(len(self.tracks)))]
        return self._load(track.frames[int(rng.integers(len(track.frames)))])


def _require_dir(path: Path, what: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{what} not found: {path}")
    if not path.is_dir():
        raise DatasetError(f"{what} is not a folder: {path}")
    return path


def read_otb_folder(root: Path) -> list[Track]:
    """Folders of OTB-style sequences: <seq>/img/*.jpg + <seq>/groundtruth_rect.txt (or a single sequence)."""
    root = _require_dir(root, "OTB sequence folder")
    seq_dirs = [root] if (root / "img").is_dir() else sorted(p for p in root.iterdir() if (p / "img").is_dir())
    if not seq_dirs:
        raise DatasetError(f"no OTB sequences (<seq>/img/) under {root}")
    tracks = []
    for seq in seq_dirs:
        gt_files = sorted(seq.glob("groundtruth_rect*.txt"))
        if not gt_files:
            raise DatasetError(f"no groundtruth_rect.txt in {seq}")
        images = sorted(p for p in (seq / "img").iterdir() if p.suffix.lower() in IMAGE_EXTS)
        boxes = []
        with gt_files[0].open(encoding="utf-8", errors="replace") as fh:
            for lineno, line in enumerate(fh, start=1):
                if line.strip():
                    boxes.append(parse_box_line(line, gt_files[0], lineno))
        if len(boxes) > len(images):
            raise DatasetError(f"{gt_files[0]}: {len(boxes)} GT lines but {len(images)} images in {seq / 'img'}")
        frames = [Frame(p, b) for p, b in zip(images, boxes) if b is not None and b[2] > 0 and b[3] > 0]
        tracks.append(Track(seq.name, frames))
    return tracks


def read_corpus_tracks(root: Path, exclude: tuple[str, ...] = ()) -> list[Track]:
    """A corpus of annotated videos (`<name>/video.mp4` + `groundtruth_rect.txt`), less the `exclude`d videos,
    decoded once into the frame cache (`tracker.corpus`) and read as OTB-style tracks."""
    tracks = []
    for seq in cached_corpus(root, exclude, exclude=True):
        tracks.extend(read_otb_folder(seq))
    return tracks


def read_got10k_raw(root: Path) -> list[Track]:
    """GOT-10k as distributed: <root>/list.txt + <seq>/{00000001.jpg, groundtruth.txt, absence.label}."""
    root = _require_dir(root, "GOT-10k folder")
    listing = root / "list.txt"
    names = ([n.strip() for n in listing.read_text().splitlines() if n.strip()] if listing.is_file()
             else sorted(p.name for p in root.iterdir() if (p / "groundtruth.txt").is_file()))
    if not names:
        raise DatasetError(f"no GOT-10k sequences (list.txt or */groundtruth.txt) under {root}")
    tracks = []
    for name in names:
        seq = root / name
        gt_path = seq / "groundtruth.txt"
        if not gt_path.is_file():
            raise DatasetError(f"{listing}: sequence {name!r} has no {gt_path}")
        lines = [ln for ln in gt_path.read_text(encoding="utf-8", errors="replace").splitlines()]
        absence_path = seq / "absence.label"
        absent = ([ln.strip() == "1" for ln in absence_path.read_text().splitlines()] if absence_path.is_file()
                  else [False] * len(lines))
        frames = []
        for k, line in enumerate(lines):
            if not line.strip():
                continue
            box = parse_box_line(line, gt_path, k + 1)
            if box is None or (k < len(absent) and absent[k]) or box[2] <= 0 or box[3] <= 0:
                continue
            frames.append(Frame(seq / f"{k + 1:08d}.jpg", box))
        tracks.append(Track(name, frames))
    return tracks


def read_crop511(root: Path, anno_json: Path) -> list[Track]:
    """pysot crop511 layout: json {video: {track: {frame: [x1, y1, x2, y2]}}}; images
    <root>/<video>/<frame>.<track>.x.jpg, each centred on the target at context 0.5 -> 127 px."""
    root = _require_dir(root, "crop511 image folder")
    anno_json = Path(anno_json)
    if not anno_json.is_file():
        raise DatasetError(f"crop511 annotation json not found: {anno_json}")
    try:
        meta = json.loads(anno_json.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{anno_json}:{exc.lineno}: invalid json: {exc.msg}") from exc
    if not isinstance(meta, dict):
        raise DatasetError(f"{anno_json}: top level must be an object of videos")
    tracks = []
    for video, video_tracks in meta.items():
        if not isinstance(video_tracks, dict):
            raise DatasetError(f"{anno_json}: video {video!r} must map track ids to frames")
        for track_id, frames in video_tracks.items():
            if not isinstance(frames, dict):
                raise DatasetError(f"{anno_json}: {video}/{track_id} must map frame ids to boxes")
            kept = []
            for frame_id in sorted(k for k in frames if k.isdigit()):
                box = frames[frame_id]
                if not (isinstance(box, list) and len(box) == 4):
                    raise DatasetError(f"{anno_json}: {video}/{track_id}/{frame_id}: box must be [x1,y1,x2,y2]")
                x1, y1, x2, y2 = (float(v) for v in box)
                w, h = x2 - x1, y2 - y1
                if w <= 0 or h <= 0:
                    continue
                # the box inside the 511 crop: the target centred, scaled so that its context is 127 px
                s = EXEMPLAR_SIZE_PX / context_size(w, h)
                cw, ch = w * s, h * s
                c = 511 // 2
                kept.append(Frame(root / video / f"{frame_id}.{track_id}.x.jpg", (c - cw / 2, c - ch / 2, cw, ch)))
            tracks.append(Track(f"{video}/{track_id}", kept))
    return tracks


# ------------------------------------------------------------------------------------------------- synthetic


class SyntheticPairSource:
    """Unlimited seeded pairs from AerialScene: a moving target, a moving camera and same-kind distractors."""

    name = "synthetic"

    def __init__(self, n_scenes: int = 12, width_px: int = 640, height_px: int = 360,
                 min_box_px: float = 6.0, extent_m: float = 300.0, px_per_m: float = 6.0) -> None:
        self.n_scenes = int(n_scenes)
        self.width_px, self.height_px = int(width_px), int(height_px)
        self.min_box_px = float(min_box_px)
        self.extent_m, self.px_per_m = float(extent_m), float(px_per_m)
        self._scenes: dict[int, AerialScene] = {}

    def _scene(self, k: int) -> AerialScene:
        if k not in self._scenes:
            self._scenes[k] = AerialScene(seed=1000 + k, extent_m=self.extent_m, px_per_m=self.px_per_m)
        return self._scenes[k]

    def _pose(self, rng: np.random.Generator, kind: str) -> dict:
        alt = float(rng.uniform(12, 40) if kind == "person" else rng.uniform(15, 90))
        pitch = float(rng.uniform(30, 88))
        return {"alt": alt, "pitch": pitch, "hfov": float(rng.uniform(50, 90)), "yaw": float(rng.uniform(0, 360)),
                "roll": float(rng.normal(0, 3)),
                # where in the image the target sits, as angle offsets from the optical axis
                "off_yaw": float(rng.uniform(-0.35, 0.35)), "off_pitch": float(rng.uniform(-0.25, 0.25))}

    def _render(self, scene: AerialScene, objects: list[SceneObject], pose: dict, target_ne: np.ndarray):
        # place the camera so that the target appears at the pose's angular offset
        pitch_to_target = max(pose["pitch"] + pose["off_pitch"] * pose["hfov"] * 0.5, 8.0)
        ground_range = pose["alt"] / math.tan(math.radians(pitch_to_target))
        yaw_to_target = pose["yaw"] + pose["off_yaw"] * pose["hfov"]
        yr = math.radians(yaw_to_target)
        cam_n = target_ne[0] - ground_range * math.cos(yr)
        cam_e = target_ne[1] - ground_range * math.sin(yr)
        return scene.render(objects, cam_n, cam_e, pose["alt"], pose["yaw"], pose["pitch"], pose["hfov"],
                            self.width_px, self.height_px, cam_roll_deg=pose["roll"])

    def _world(self, rng: np.random.Generator):
        kind = str(rng.choice(["car", "car", "person", "truck"]))
        lim = self.extent_m * 0.3
        pos = rng.uniform(-lim, lim, 2)
        heading = float(rng.uniform(0, 360))
        color = random_color_bgr(rng)
        scale = float(rng.uniform(0.85, 1.15))
        size = tuple(v * scale for v in KIND_SIZE_M[kind])
        others = []
        for _ in range(int(rng.integers(0, 5))):
            okind = kind if rng.random() < 0.8 else str(rng.choice(["car", "person", "truck"]))
            spread = 3.0 if kind == "person" else 8.0
            off = rng.normal(0, spread, 2)
            min_gap_m = 0.6 * (size[0] + KIND_SIZE_M[okind][0]) + 0.5
            if np.hypot(*off) < min_gap_m:  # keep objects from overlapping
                off = off / max(np.hypot(*off), 1e-6) * min_gap_m
            ocolor = color if rng.random() < 0.3 else random_color_bgr(rng)
            others.append((okind, off, float(heading + rng.normal(0, 25)), ocolor,
                           tuple(v * rng.uniform(0.85, 1.15) for v in KIND_SIZE_M[okind])))
        speed = {"car": rng.uniform(0, 12), "truck": rng.uniform(0, 8), "person": rng.uniform(0, 2.5)}[kind]
        return kind, pos, heading, color, size, others, float(speed)

    def _objects(self, world, dt_s: float, rng: np.random.Generator) -> tuple[list[SceneObject], np.ndarray]:
        kind, pos, heading, color, size, others, speed = world
        h = math.radians(heading)
        p = pos + speed * dt_s * np.array([math.cos(h), math.sin(h)])
        objs = [SceneObject(kind, float(p[0]), float(p[1]), heading + dt_s * 5.0, *size, color)]
        for okind, off, oh, ocol, osize in others:
            q = pos + off + speed * dt_s * np.array([math.cos(math.radians(oh)), math.sin(math.radians(oh))])
            objs.append(SceneObject(okind, float(q[0]), float(q[1]), oh, *osize, ocol))
        return objs, p

    def _view(self, rng: np.random.Generator, scene: AerialScene, world, pose: dict,
              dt_s: float) -> tuple[np.ndarray, tuple] | None:
        objs, p = self._objects(world, dt_s, rng)
        img, boxes = self._render(scene, objs, pose, p)
        box = boxes[0]
        if box is None or min(box.w, box.h) < self.min_box_px:
            return None
        # reject views where the box is clipped by the image border (its size would lie)
        if box.x <= 0.5 or box.y <= 0.5 or box.x + box.w >= self.width_px - 0.5 or box.y + box.h >= self.height_px - 0.5:
            return None
        return img, box.as_tuple()

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, tuple, np.ndarray, tuple]:
        for _ in range(20):
            scene = self._scene(int(rng.integers(self.n_scenes)))
            world = self._world(rng)
            pose_z = self._pose(rng, world[0])
            pose_x = dict(pose_z)
            # the camera moves a little between the two views
            pose_x.update(alt=pose_z["alt"] * float(rng.uniform(0.8, 1.25)),
                          pitch=float(np.clip(pose_z["pitch"] + rng.normal(0, 5), 25, 89)),
                          yaw=pose_z["yaw"] + float(rng.normal(0, 12)), roll=float(rng.normal(0, 3)),
                          off_yaw=float(rng.uniform(-0.35, 0.35)), off_pitch=float(rng.uniform(-0.25, 0.25)))
            dt = float(rng.uniform(0.1, 2.5))
            z = self._view(rng, scene, world, pose_z, 0.0)
            x = self._view(rng, scene, world, pose_x, dt) if z is not None else None
            if z is not None and x is not None:
                return z[0], z[1], x[0], x[1]
        raise DatasetError("synthetic generator found no visible target in 20 tries (min_box_px too large?)")

    def sample_frame(self, rng: np.random.Generator) -> tuple[np.ndarray, tuple]:
        z_img, z_box, _, _ = self.sample(rng)
        return z_img, z_box


# ------------------------------------------------------------------------------------------------- mixing


@dataclass(frozen=True)
class PairConfig:
    """Pair-level settings shared by all sources."""

    neg_prob: float = 0.05  # probability that the search comes from another random target
    gray_prob: float = 0.0  # probability of a grey pair (both branches)
    template_aug: AugmentParams = TEMPLATE_AUG
    search_aug: AugmentParams = SEARCH_AUG
    max_retries: int = 50  # replacement draws after corrupt images before giving up
    negative_background: bool = False  # negative pairs get background labels (False: positive ones, reference)
    threshold_quirk: bool = True  # the reference's raw d^2 on the soft maps' threshold (labels._soft_map)


class PairDataset(torch.utils.data.Dataset):
    """`pairs_per_epoch` pairs drawn from weighted sources; item i of epoch e is a pure function of (seed, e, i)."""

    def __init__(self, sources: list[PairSource], weights: list[float], pairs_per_epoch: int, seed: int,
                 pair: PairConfig = PairConfig()) -> None:
        if not sources:
            raise DatasetError("no training datasets configured")
        if len(weights) != len(sources) or any(w < 0 for w in weights) or sum(weights) <= 0:
            raise DatasetError(f"dataset weights must be >= 0 with a positive sum; got {weights}")
        self.sources = sources
        self.probs = np.asarray(weights, np.float64) / float(sum(weights))
        self.pairs_per_epoch = int(pairs_per_epoch)
        self.seed = int(seed)
        self.pair = pair
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.pairs_per_epoch

    def _draw(self, rng: np.random.Generator) -> tuple[np.ndarray, tuple, np.ndarray, tuple, bool]:
        src = self.sources[int(rng.choice(len(self.sources), p=self.probs))]
        neg = bool(self.pair.neg_prob > rng.random())
        if neg:
            z_img, z_box = src.sample_frame(rng)
            other = self.sources[int(rng.choice(len(self.sources), p=self.probs))]
            x_img, x_box = other.sample_frame(rng)
        else:
            z_img, z_box, x_img, x_box = src.sample(rng)
        return z_img, z_box, x_img, x_box, neg

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, self.epoch, int(index)])
        corrupt = 0
        for _ in range(self.pair.max_retries + 1):
            try:
                z_img, z_box, x_img, x_box, neg = self._draw(rng)
                break
            except CorruptImage as exc:
                corrupt += 1
                log.warning("skipping corrupt image (%s)", exc)
        else:
            raise DatasetError(f"{corrupt} corrupt images in a row; check the dataset files")
        gray = bool(self.pair.gray_prob > rng.random())
        z, _ = augmented_crop(z_img, z_box, EXEMPLAR_SIZE_PX, self.pair.template_aug, rng, gray=gray)
        x, box = augmented_crop(x_img, x_box, SEARCH_SIZE_PX, self.pair.search_aug, rng, gray=gray)
        lab = build_labels(box, rng, self.pair.threshold_quirk)  # negatives keep positive labels: reference behaviour, unless asked
        if neg and self.pair.negative_background:
            lab = background_labels(lab, rng)
        return {
            "template": torch.from_numpy(np.ascontiguousarray(z.transpose(2, 0, 1))),
            "search": torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))),
            "label_cls1": torch.from_numpy(lab.cls1),
            "label_cls2": torch.from_numpy(lab.cls2),
            "label_loc": torch.from_numpy(lab.loc),
            "label_loc_weight": torch.from_numpy(lab.loc_weight),
            "box": torch.tensor(box, dtype=torch.float32),
            "negative": torch.tensor(neg),
            "n_corrupt": torch.tensor(corrupt),
        }

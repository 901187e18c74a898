"""Pseudo-label tracks: the teacher (NanoTrack v2) follows objects that the ground truth does not name, started
on edge-dense proposal boxes away from the annotated target; a track is kept only when it passes a
forward-backward check. Written as one JSON file that the `pseudo` training source reads; see
docs/training.md § Pseudo-labels. Run: `python -m tracker.train.pseudo --corpus DIR --out FILE`.
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from tracker.baselines import NanoTracker
from tracker.corpus import cached_corpus, cached_sequence, list_corpus
from tracker.train.data import Frame, Track, parse_box_line
from tracker.types import DatasetError

log = logging.getLogger(__name__)

FORMAT_VERSION = 1


@dataclass(frozen=True)
class PseudoConfig:
    """How proposals are drawn and which tracks are kept."""

    proposals_per_start: int = 6  # candidate boxes per start frame [1, 100]
    starts_per_video: int = 4  # start frames per video [1, 100]
    track_frames: int = 30  # frames followed forward (then back) [2, 1000]
    min_side_px: float = 12.0  # smallest proposal side
    max_side_frac: float = 0.25  # largest proposal side, as a fraction of the shorter image side
    min_edge_density: float = 0.08  # fraction of Canny edge pixels inside a proposal
    max_gt_iou: float = 0.05  # proposals overlapping the annotated target more than this are dropped
    fb_min_iou: float = 0.5  # forward-backward: the box tracked back must overlap the start box this much
    min_score: float = 0.6  # every forward step's teacher score must reach this
    max_area_change: float = 2.5  # a kept track's box area stays within this factor of the start


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    ax2, ay2, bx2, by2 = a[0] + a[2], a[1] + a[3], b[0] + b[2], b[1] + b[3]
    iw = max(0.0, min(ax2, bx2) - max(a[0], b[0]))
    ih = max(0.0, min(ay2, by2) - max(a[1], b[1]))
    inter = iw * ih
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def saliency_map(frame: np.ndarray, side_px: int = 128) -> np.ndarray:
    """Spectral-residual saliency (Hou & Zhang, CVPR 2007) at the frame's size, in [0, 1]."""
    h, w = frame.shape[:2]
    small = cv2.resize(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), (side_px, side_px)).astype(np.float32)
    spectrum = np.fft.fft2(small)
    log_amp = np.log(np.abs(spectrum) + 1e-6)
    residual = log_amp - cv2.blur(log_amp, (3, 3))
    sal = np.abs(np.fft.ifft2(np.exp(residual + 1j * np.angle(spectrum)))) ** 2
    sal = cv2.GaussianBlur(sal.astype(np.float32), (9, 9), 2.5)
    sal = cv2.resize(sal, (w, h))
    return (sal - sal.min()) / max(float(sal.max() - sal.min()), 1e-9)


def propose(frame: np.ndarray, avoid: list[tuple[float, ...]], n: int, cfg: PseudoConfig,
            rng: np.random.Generator) -> list[tuple[float, float, float, float]]:
    """Up to `n` object-like boxes: the connected blobs of the thresholded saliency map whose boxes are
    edge-rich (Canny), inside the size limits, away from `avoid` and from each other, in random order."""
    h, w = frame.shape[:2]
    gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    integral = cv2.integral((cv2.Canny(gray, 80, 160) > 0).astype(np.float32))
    sal = saliency_map(frame)
    max_side = max(cfg.min_side_px + 1, cfg.max_side_frac * min(h, w))
    candidates: list[tuple[float, float, float, float]] = []
    for thr in (3.0, 2.0):
        mask = (sal > min(0.95, thr * float(sal.mean()))).astype(np.uint8)
        count, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        for x, y, bw, bh, _area in stats[1:count]:
            sized = cfg.min_side_px <= bw <= max_side and cfg.min_side_px <= bh <= max_side and 0.25 <= bw / bh <= 4
            if sized and x > 0 and y > 0 and x + bw < w - 1 and y + bh < h - 1:
                candidates.append((float(x), float(y), float(bw), float(bh)))
    out: list[tuple[float, float, float, float]] = []
    for k in rng.permutation(len(candidates)):
        if len(out) >= n:
            break
        box = candidates[int(k)]
        x0, y0, x1, y1 = int(box[0]), int(box[1]), int(box[0] + box[2]), int(box[1] + box[3])
        density = (integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]) / max(
            1, (x1 - x0) * (y1 - y0))
        if density < cfg.min_edge_density:
            continue
        if any(_iou(box, a) > cfg.max_gt_iou for a in avoid) or any(_iou(box, o) > 0.1 for o in out):
            continue
        out.append(box)
    return out


def _follow(tracker: NanoTracker, frames: list[np.ndarray], box: tuple[float, ...]) -> tuple[list, float]:
    tracker.initialize(frames[0], box)
    boxes, low = [tuple(box)], 1.0
    for f in frames[1:]:
        r = tracker.track(f)
        if r.box is None:
            return boxes, 0.0
        boxes.append((r.box.x, r.box.y, r.box.w, r.box.h))
        low = min(low, float(r.score))
    return boxes, low


def track_proposal(tracker: NanoTracker, frames: list[np.ndarray], box: tuple[float, ...],
                   cfg: PseudoConfig) -> list[tuple[float, ...]] | None:
    """The teacher's boxes over `frames` from `box`, or None when the track fails the checks: a step's score
    below min_score, the area changing more than max_area_change, or tracked back from the last frame the box
    returning to overlap `box` by less than fb_min_iou."""
    fwd, low = _follow(tracker, frames, box)
    if len(fwd) != len(frames) or low < cfg.min_score:
        return None
    a0 = box[2] * box[3]
    if any(not (1 / cfg.max_area_change <= b[2] * b[3] / a0 <= cfg.max_area_change) for b in fwd):
        return None
    back, _ = _follow(tracker, frames[::-1], fwd[-1])
    if len(back) != len(frames) or _iou(back[-1], tuple(box)) < cfg.fb_min_iou:
        return None
    return fwd


def _gt_boxes(path: Path) -> list[tuple[float, ...] | None]:
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    return [parse_box_line(ln, path, i + 1) for i, ln in enumerate(lines)]


def generate(corpus: Path, exclude: tuple[str, ...], cfg: PseudoConfig, seed: int,
             nano_model: str | None = None) -> dict:
    """Pseudo-label tracks for every corpus video not in `exclude` (the validation videos)."""
    rng = np.random.default_rng(seed)
    tracker = NanoTracker(nano_model)
    videos = {v.name: v for v in list_corpus(corpus)}
    seq_dirs = cached_corpus(corpus, exclude, exclude=True)
    result: dict = {"version": FORMAT_VERSION, "corpus": str(corpus), "exclude": list(exclude), "seed": seed,
                    "config": cfg.__dict__, "tracks": [], "stats": {}}
    tried = kept = 0
    t0 = time.perf_counter()
    for seq in seq_dirs:
        images = sorted((seq / "img").glob("*.jpg"))
        gt = _gt_boxes(seq / "groundtruth_rect.txt")
        step = max(1, len(images) // (cfg.starts_per_video + 1))
        n_len = min(cfg.track_frames, len(images))
        for s in range(cfg.starts_per_video):
            start = min(s * step, len(images) - n_len)
            frames = [cv2.imread(str(p)) for p in images[start:start + n_len]]
            avoid = [b for b in gt[start:start + n_len] if b is not None]
            for box in propose(frames[0], avoid[:1], cfg.proposals_per_start, cfg, rng):
                tried += 1
                boxes = track_proposal(tracker, frames, box, cfg)
                if boxes is None:
                    continue
                # the track must stay off the annotated target (it may drift onto it)
                if any(g is not None and _iou(b, g) > 0.3 for b, g in zip(boxes, gt[start:start + n_len])):
                    continue
                kept += 1
                result["tracks"].append({"video": seq.name, "start": start + 1,
                                         "boxes": [[round(v, 2) for v in b] for b in boxes]})
        log.info("pseudo: %s done (%d of %d kept so far, %.0f s)", seq.name, kept, tried, time.perf_counter() - t0)
    result["stats"] = {"tried": tried, "kept": kept, "seconds": round(time.perf_counter() - t0, 1),
                       "videos": len(seq_dirs), "known_videos": sorted(videos)}
    return result


def read_pseudo_tracks(path: Path, corpus: Path | None = None) -> list[Track]:
    """The tracks of a pseudo-label file as training tracks over the cached frames of its corpus videos."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"pseudo-label file not found: {path} (make it with python -m tracker.train.pseudo)")
    try:
        blob = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}:{exc.lineno}: invalid json: {exc.msg}") from exc
    if blob.get("version") != FORMAT_VERSION:
        raise DatasetError(f"{path}: version {blob.get('version')!r}; this reader takes {FORMAT_VERSION}")
    root = Path(corpus or blob["corpus"])
    videos = {v.name: v for v in list_corpus(root)}
    dirs: dict[str, Path] = {}
    tracks = []
    for i, t in enumerate(blob["tracks"]):
        name = t["video"]
        if name not in videos:
            raise DatasetError(f"{path}: track {i} names video {name!r}, not in the corpus at {root}")
        if name not in dirs:
            dirs[name] = cached_sequence(videos[name])
        frames = [Frame(dirs[name] / "img" / f"{t['start'] + k:06d}.jpg", tuple(b)) for k, b in enumerate(t["boxes"])]
        tracks.append(Track(f"{name}#pseudo{i}", frames))
    return tracks


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tracker.train.pseudo", description=__doc__.split("\n")[0])
    p.add_argument("--corpus", required=True, help="corpus folder (<name>/video.mp4 + groundtruth_rect.txt)")
    p.add_argument("--exclude", nargs="*", default=[], help="videos left out (the validation videos)")
    p.add_argument("--out", required=True, help="pseudo-label JSON file to write")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--nano-model", default=None, help="NanoTrack model folder (default: the shipped one)")
    p.add_argument("--starts-per-video", type=int, default=PseudoConfig.starts_per_video)
    p.add_argument("--proposals-per-start", type=int, default=PseudoConfig.proposals_per_start)
    p.add_argument("--track-frames", type=int, default=PseudoConfig.track_frames)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg = PseudoConfig(proposals_per_start=args.proposals_per_start, starts_per_video=args.starts_per_video,
                       track_frames=args.track_frames)
    out = Path(args.out)
    if out.exists():
        raise SystemExit(f"{out} exists; choose another --out or remove it first")
    result = generate(Path(args.corpus), tuple(args.exclude), cfg, args.seed, args.nano_model)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result))
    s = result["stats"]
    print(f"pseudo-labels: {s['kept']} of {s['tried']} proposals kept over {s['videos']} videos in {s['seconds']} s "
          f"-> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

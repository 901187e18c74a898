"""Training targets on the 11x11 score grid: cls1 (CE with ignore bands), soft cls2, loc distances, IoU weights.

Reproduces the SGDViT/HiFT target builder as SGDVIT_FACTS section 3 describes it, quirks included (numpy's
wrap-around of negative slice starts at the border; cells exactly on the weight threshold keep their raw d^2).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OUTPUT_SIZE = 11  # score-grid cells per side
GRID_STRIDE_PX = 16  # crop pixels between cell centres
GRID_OFFSET_PX = 63  # crop x/y of cell (0, 0)
HALF_SEARCH_PX = 143  # 287 // 2: scale of the tanh-encoded distances
LABEL_RANGE = 4  # grid-distance scale of d^2 (cancels in the normalisation, kept for the thresholds)


@dataclass(frozen=True)
class Labels:
    """Targets for one search crop."""

    cls1: np.ndarray  # [11, 11] int64: 1 positive, 0 sampled negative, -1 / -2 ignored
    cls2: np.ndarray  # [11, 11] float32 soft centre map in [0, 1]
    loc: np.ndarray  # [4, 11, 11] float32 tanh([l, r, t, b] / 143)
    loc_weight: np.ndarray  # [11, 11] float32 IoU-loss weights


def cell_index(coord_px: float) -> int:
    """Grid cell of a crop coordinate: int(clip((c - 63) / 16, 0, 10))."""
    return int(np.clip((coord_px - GRID_OFFSET_PX) / GRID_STRIDE_PX, 0, OUTPUT_SIZE - 1))


def cell_centres_px() -> np.ndarray:
    """Crop pixel coordinate of each cell centre along one axis: 63, 79, ..., 223."""
    return GRID_OFFSET_PX + GRID_STRIDE_PX * np.arange(OUTPUT_SIZE, dtype=np.float64)


def _soft_map(d2: np.ndarray, threshold: float, quirk: bool = True) -> np.ndarray:
    """1 - normalised d^2 inside d^2 < threshold, 0 outside; where d^2 == threshold the raw d^2 with `quirk`
    (the reference's bug: a cls2 target or IoU weight of 16-64, unbounded below in BCE), else 0."""
    out = d2.astype(np.float64).copy()
    if not quirk:
        out[d2 == threshold] = 0.0
    inside = d2 < threshold
    vals = d2[inside]
    if vals.size:
        span = vals.max() - vals.min()
        out[inside] = 1.0 - (vals - vals.min()) / span if span > 0 else 1.0
    out[d2 > threshold] = 0.0
    return out


def build_labels(box_xyxy_px: tuple[float, float, float, float], rng: np.random.Generator,
                 threshold_quirk: bool = True) -> Labels:
    """Targets for a target box (x1, y1, x2, y2) in 287-crop pixels; `rng` draws the sampled negatives.
    `threshold_quirk` keeps the reference's raw-d^2 values on the soft maps' threshold (see _soft_map)."""
    x1, y1, x2, y2 = (float(v) for v in box_xyxy_px)
    ix1, iy1, ix2, iy2 = cell_index(x1), cell_index(y1), cell_index(x2), cell_index(y2)
    w = ix2 - ix1 + 1
    h = iy2 - iy1 + 1
    n = OUTPUT_SIZE

    cls1 = np.full((n, n), -1, np.int64)
    # plain Python ints in the slices: a negative start wraps around exactly as in the reference
    cls1[iy1 - h // 4: iy2 + 1 + h // 4, ix1 - w // 4: ix2 + 1 + w // 4] = -2
    cls1[iy1 + h // 4: iy2 + 1 - h // 4, ix1 + w // 4: ix2 + 1 - w // 4] = 1
    n_pos = int((cls1 == 1).sum())
    candidates = np.flatnonzero(cls1 == -1)
    n_neg = min(int(2.5 * n_pos), candidates.size)
    if n_neg > 0:
        cls1.flat[rng.choice(candidates, n_neg, replace=False)] = 0

    cx_cell = cell_index((x1 + x2) / 2.0)
    cy_cell = cell_index((y1 + y2) / 2.0)
    jj, ii = np.meshgrid(np.arange(n), np.arange(n))
    d2 = (LABEL_RANGE * (jj - cx_cell)) ** 2 + (LABEL_RANGE * (ii - cy_cell)) ** 2
    radius = (w // 2 + h // 2) * LABEL_RANGE
    cls2 = _soft_map(d2, (radius / 1.2) ** 2, threshold_quirk)
    weight = _soft_map(d2, (radius / 1.5) ** 2, threshold_quirk)
    strong = np.flatnonzero(weight > 0.8)
    n_boost = strong.size // 4
    if n_boost > 0:
        weight.flat[rng.choice(strong, n_boost, replace=False)] = 1.5

    centres = cell_centres_px()
    gx = centres[None, :].repeat(n, 0)
    gy = centres[:, None].repeat(n, 1)
    loc = np.tanh(np.stack([gx - x1, x2 - gx, gy - y1, y2 - gy]) / HALF_SEARCH_PX)
    return Labels(cls1=cls1, cls2=cls2.astype(np.float32), loc=loc.astype(np.float32),
                  loc_weight=weight.astype(np.float32))


def background_labels(positive: Labels, rng: np.random.Generator, n_cells: int = 24) -> Labels:
    """Targets for a negative pair: `n_cells` random cells background (cls1 0, the rest ignored), an empty
    centre map and no box loss. 24 cells ~ the 2.5 x positives a typical positive pair samples."""
    n = OUTPUT_SIZE
    cls1 = np.full((n, n), -1, np.int64)
    cls1.flat[rng.choice(n * n, min(n_cells, n * n), replace=False)] = 0
    return Labels(cls1=cls1, cls2=np.zeros((n, n), np.float32), loc=positive.loc,
                  loc_weight=np.zeros((n, n), np.float32))

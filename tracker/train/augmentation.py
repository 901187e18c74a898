"""Template/search crops with the reference augmentation: shift, scale, blur, colour, flip and grey.

The reference pre-crops every frame to a 511 image (target at context 0.5 scaled to 127) and then cuts the
127/287 crop with random shift and scale from its centre. We compose both steps into one affine warp of the
original frame (same geometry, one resampling instead of two), padding with the frame's channel mean.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

EXEMPLAR_SIZE_PX = 127
SEARCH_SIZE_PX = 287
CROP511_SIZE_PX = 511
CONTEXT_AMOUNT = 0.5

# PCA-like colour basis of the pysot family (applied as image -= basis @ N(0, I), channels reversed)
RGB_VAR = np.array([[-0.55919361, 0.98062831, -0.41940627],
                    [1.72091413, 0.19879334, -1.82968581],
                    [4.64467907, 4.73710203, 4.88324118]], np.float32)


@dataclass(frozen=True)
class AugmentParams:
    """One branch's augmentation (values of SGDVIT_FACTS s.3 by default: the template row)."""

    shift_px: float = 4.0  # max shift of the crop window, in 511-image pixels
    scale: float = 0.05  # max relative scale change, drawn independently for x and y
    blur: float = 0.0  # probability of a random line-kernel blur
    flip: float = 0.0  # probability of a horizontal flip
    color: float = 1.0  # probability of the PCA colour offset
    gray: float = 0.0  # probability of converting to grey


TEMPLATE_AUG = AugmentParams()
SEARCH_AUG = AugmentParams(shift_px=64.0, scale=0.18, blur=0.2, flip=0.0, color=1.0, gray=0.0)


def context_size(w: float, h: float, context: float = CONTEXT_AMOUNT) -> float:
    """s_z = sqrt((w + p)(h + p)) with p = context * (w + h)."""
    p = context * (w + h)
    return math.sqrt(max((w + p) * (h + p), 1e-6))


def _uniform(rng: np.random.Generator) -> float:
    return float(rng.uniform(-1.0, 1.0))


def _blur(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    size = int(rng.choice(np.arange(5, 46, 2)))
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    wx = float(rng.random())
    kernel[:, c] += wx / size
    kernel[c, :] += (1.0 - wx) / size
    return cv2.filter2D(image, -1, kernel)


def augmented_crop(image: np.ndarray, box_xywh: tuple[float, float, float, float], out_size_px: int,
                   params: AugmentParams, rng: np.random.Generator,
                   gray: bool | None = None) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Crop `out_size_px` around the box with augmentation; returns (float32 HxWx3 BGR 0..255, box x1y1x2y2).

    `gray` forces the grey decision (the reference draws it once per pair, for both branches).
    """
    x, y, w, h = (float(v) for v in box_xywh)
    cx, cy = x + w / 2.0, y + h / 2.0
    scale_z = EXEMPLAR_SIZE_PX / context_size(w, h)
    # geometry in the virtual 511 image: the target centred at 255, scaled by scale_z
    half = CROP511_SIZE_PX // 2
    bw, bh = w * scale_z, h * scale_z
    crop_w = crop_h = float(out_size_px - 1)
    sx = sy = 1.0
    if params.scale:
        sx = min(1.0 + _uniform(rng) * params.scale, CROP511_SIZE_PX / crop_w)
        sy = min(1.0 + _uniform(rng) * params.scale, CROP511_SIZE_PX / crop_h)
        crop_w, crop_h = crop_w * sx, crop_h * sy
    x1c, y1c = half - crop_w / 2.0, half - crop_h / 2.0
    x2c, y2c = x1c + crop_w, y1c + crop_h
    if params.shift_px:
        dx = _uniform(rng) * params.shift_px
        dy = _uniform(rng) * params.shift_px
        dx = max(-x1c, min(CROP511_SIZE_PX - 1 - x2c, dx))
        dy = max(-y1c, min(CROP511_SIZE_PX - 1 - y2c, dy))
        x1c, x2c, y1c, y2c = x1c + dx, x2c + dx, y1c + dy, y2c + dy
    # target box inside the output crop
    bx1, by1 = (half - bw / 2.0 - x1c) / sx, (half - bh / 2.0 - y1c) / sy
    bx2, by2 = (half + bw / 2.0 - x1c) / sx, (half + bh / 2.0 - y1c) / sy
    # original -> virtual 511 -> crop, composed into one affine map
    ax = (out_size_px - 1) / (x2c - x1c) * scale_z
    ay = (out_size_px - 1) / (y2c - y1c) * scale_z
    bxo = (half - cx * scale_z - x1c) * (out_size_px - 1) / (x2c - x1c)
    byo = (half - cy * scale_z - y1c) * (out_size_px - 1) / (y2c - y1c)
    mapping = np.array([[ax, 0.0, bxo], [0.0, ay, byo]], np.float64)
    src = image
    if gray is None:
        gray = bool(params.gray > rng.random())
    if gray:
        src = cv2.cvtColor(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    pad = tuple(float(v) for v in cv2.mean(src)[:3])  # per-channel image mean (numpy's is ~30x slower)
    crop = cv2.warpAffine(src, mapping, (out_size_px, out_size_px), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=pad).astype(np.float32)
    if params.color > rng.random():
        offset = (RGB_VAR @ rng.standard_normal((3, 1)).astype(np.float32))[::-1].reshape(3)
        crop = crop - offset
    if params.blur > rng.random():
        crop = _blur(crop, rng)
    box = (bx1, by1, bx2, by2)
    if params.flip > rng.random():
        crop = np.ascontiguousarray(crop[:, ::-1])
        box = (out_size_px - 1 - bx2, by1, out_size_px - 1 - bx1, by2)
    return crop, box

"""SGDViTTracker: runs the SGDViT network on a video, one `track()` call per frame.

Pre/post-processing follows the reference tracker (facts section 4): context-0.5 template crop with mean padding,
287 search crop (one cv2.warpAffine into a preallocated buffer), fused score, scale/ratio penalty, cosine window,
size learning rate, box decode and clipping to the frame.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from tracker import checkpoint as ckpt
from tracker.checkpoint import load_state_strict
from tracker.config import SGDViTTrackerConfig
from tracker.model import bf16_supported, build_sgdvit
from tracker.types import BoxXYWH, TrackerError, TrackResult
from tracker.validation import check_box, check_frame
from tracker.warmup import exercise

logger = logging.getLogger(__name__)

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "sgdvit_default.safetensors"
STRIDE_PX = 16  # score-map cell spacing in search-crop pixels (cfg.ANCHOR.STRIDE)
LOC_CLAMP = 0.99  # tanh-encoded distances outside (-1, 1) are clamped to +-0.99 before atanh
SIZE_BIAS_RANGE = (0.67, 1.5)  # size_calibration: a first-frame size error beyond this is not the head's bias


def _finite(*arrays: np.ndarray) -> bool:
    return all(bool(np.isfinite(a).all()) for a in arrays)


def _change(r: np.ndarray) -> np.ndarray:
    return np.maximum(r, 1.0 / r)


def _sz(w: np.ndarray | float, h: np.ndarray | float) -> np.ndarray | float:
    pad = (w + h) * 0.5
    return np.sqrt((w + pad) * (h + pad))


def crop_affine(
    frame: np.ndarray,
    center_xy: tuple[float, float],
    crop_px: float,
    out_px: int,
    fill: tuple[float, ...],
    dst: np.ndarray,
) -> np.ndarray:
    """Square crop of side round(crop_px) around `center_xy`, resized to out_px, in one warpAffine into `dst`.

    Same pixels as the reference's pad-then-slice-then-resize: the crop starts at floor(c - (sz+1)/2 + 0.5),
    spans sz pixels, and cv2's bilinear sampling at pixel centres; outside the frame is the channel mean.
    """
    sz = float(round(crop_px))
    if sz < 1:
        sz = 1.0
    c = (sz + 1) / 2
    xmin = math.floor(center_xy[0] - c + 0.5)
    ymin = math.floor(center_xy[1] - c + 0.5)
    a = sz / out_px
    # output pixel u samples source x = xmin + (u + 0.5) * a - 0.5 (cv2.resize's pixel-centre convention)
    m = np.array([[a, 0.0, xmin + 0.5 * a - 0.5], [0.0, a, ymin + 0.5 * a - 0.5]], dtype=np.float64)
    cv2.warpAffine(
        frame,
        m,
        (out_px, out_px),
        dst=dst,
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=fill,
    )
    return dst


def _resolve_device(device: str | torch.device) -> torch.device:
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise TrackerError(f"device={device!r} is not a torch device (use 'cpu' or 'cuda[:N]')") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise TrackerError(f"device={device!r} requested but CUDA is not available; use device='cpu'")
    return dev


def _load_model(checkpoint: str | Path | None, device: torch.device) -> nn.Module:
    path = Path(checkpoint) if checkpoint is not None else DEFAULT_WEIGHTS
    if not path.is_file():
        if checkpoint is None:
            raise TrackerError(
                f"default SGDViT weights not found at {path}. Get them by training "
                "(`followme train config/train/default.yaml`, then `python -m tracker.train.tools export "
                f"runs/<run>/checkpoints/best.pt {path}`) or pass checkpoint=PATH "
                "(a project .safetensors, a training run .pt, or the official .pth)"
            )
        raise TrackerError(f"checkpoint not found: {path}")
    if path.suffix in (".pth", ".pt"):
        blob = _torch_load(path)
        if isinstance(blob, dict) and "model" in blob and "optimizer" in blob:
            return _from_training_checkpoint(path, blob)
        return ckpt.load_official(path)
    return ckpt.load(path, map_location=str(device))


def _torch_load(path: Path) -> object:
    import pickle

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        # Training checkpoints also hold optimizer / numpy RNG state, which the safe loader refuses.
        logger.info("%s holds more than tensors (a training checkpoint); loading it in full", path)
        return torch.load(path, map_location="cpu", weights_only=False)


def _from_training_checkpoint(path: Path, blob: dict) -> nn.Module:
    """Weights from a `followme train` run checkpoint (runs/<run>/checkpoints/*.pt)."""
    variant = blob.get("variant") or "reference"
    model = build_sgdvit(variant)
    load_state_strict(model, blob["model"], source=str(path))
    logger.info("loaded SGDViT (%s) weights from training checkpoint %s", variant, path)
    return model.eval()


@dataclass(frozen=True)
class SearchHit:
    """One candidate from `SGDViTTracker.search`: a box in frame pixels, its confidence (as TrackResult.score)
    and its template check (as TrackResult.verification)."""

    box: BoxXYWH
    score: float
    verification: float
    core_verification: float = math.nan  # the same on the central cells only (less of the template's context)


class SGDViTTracker:
    """The SGDViT tracker behind the project's Tracker protocol.

    `score` in TrackResult is a confidence in [0, 1]: the mean of the foreground softmax probability (cls1) and
    the sigmoid of the cls2 logit at the chosen cell. The reference's raw fused score (probability + raw logit,
    unbounded, used for the size learning rate as in the reference) is in `last_raw_score`.
    """

    name = "sgdvit"

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        device: str | torch.device = "cpu",
        precision: str = "bf16",
        model: nn.Module | None = None,
        gumbel_seed: int | None = None,
        **hyperparams: float,
    ) -> None:
        # the authors' code samples the saliency mask's Gumbel noise at inference too; with a seed this tracker
        # does the same (reseeded at every initialize, so a sequence's draws repeat), None = noise-free argmax
        if gumbel_seed is not None and (isinstance(gumbel_seed, bool) or not isinstance(gumbel_seed, int)
                                        or gumbel_seed < 0):
            raise TrackerError(f"gumbel_seed={gumbel_seed!r} must be a non-negative integer or None")
        self.gumbel_seed = gumbel_seed
        SGDViTTrackerConfig.from_kwargs(**hyperparams)  # bad values fail before any weights load
        if precision not in ("bf16", "fp32"):
            raise TrackerError(f"precision={precision!r} is not allowed; choose 'bf16' or 'fp32'")
        self.device = _resolve_device(device)
        if precision == "bf16" and self.device.type == "cpu" and not bf16_supported():
            logger.warning("bf16 requested but this CPU has no native bf16 (AMX / AVX512-BF16); using fp32")
            precision = "fp32"
        self.precision = precision
        # Weights stay fp32; bf16 runs under autocast, so the model can keep its precision-critical
        # parts (the saliency projection that feeds an argmax) in fp32 and use its cached bf16 twin.
        self.dtype = torch.float32
        net = model if model is not None else _load_model(checkpoint, self.device)
        # the weights' own tracking-step values (stored at export, chosen on validation data), then the caller's
        defaults = dict(getattr(net, "tracking_defaults", {}) or {})
        self.config = SGDViTTrackerConfig.from_kwargs(**{**defaults, **hyperparams})
        self.model = net.to(device=self.device, dtype=self.dtype).eval()
        cfg = getattr(net, "config", None)
        self.template_px = int(getattr(cfg, "template_size_px", 127))
        self.search_px = int(getattr(cfg, "search_size_px", 287))
        self._z_buf = np.empty((self.template_px, self.template_px, 3), np.uint8)
        # track() and search() each have their own crop buffers: a lost-target search may run on another thread
        # while track() runs (app/pipeline/reacquire.py); initialize() and resume() must not run beside either
        self._x_buf, self._x_tensor = self._crop_buffers()
        self._search_x_buf, self._search_x_tensor = self._crop_buffers()
        self._grid_n = 0
        self._zf: object | None = None
        self._frame_hw: tuple[int, int] | None = None
        self._frame_index = 0
        self.last_raw_score = math.nan
        self.last_confidence = math.nan  # the heads' confidence before the template-check gate
        self._template_vec: np.ndarray | None = None
        self._search_map: np.ndarray | None = None
        self._size_gain = np.ones(2)  # (w, h) factors on the head's sizes (size_calibration)

    def _crop_buffers(self) -> tuple[np.ndarray, torch.Tensor]:
        """A search crop's HWC buffer and its network input (channels_last: the crop copies in without a
        transpose, and the network runs channels_last)."""
        tensor = torch.empty((1, 3, self.search_px, self.search_px), dtype=self.dtype, device=self.device)
        return np.empty((self.search_px, self.search_px, 3), np.uint8), tensor.contiguous(
            memory_format=torch.channels_last)

    def _autocast(self) -> torch.autocast:
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16")

    # -- geometry helpers ------------------------------------------------------------------------------------
    def _prepare_grid(self, n: int) -> None:
        """Cell centres (relative to the crop centre) and the cosine window for an n x n score map."""
        offset = (self.search_px - 1 - STRIDE_PX * (n - 1)) / 2.0  # 63 for 287 / 11
        coords = offset + STRIDE_PX * np.arange(n) - self.search_px // 2
        self._cell_x = np.tile(coords, n)  # row-major: index = i * n + j, x from column j
        self._cell_y = np.repeat(coords, n)
        hanning = np.hanning(n)
        self._window = np.outer(hanning, hanning).ravel()
        self._grid_n = n

    def _context_size(self, w: float, h: float) -> float:
        pad = self.config.context_amount * (w + h)
        return math.sqrt((w + pad) * (h + pad))

    # -- protocol ----------------------------------------------------------------------------------------------
    def initialize(
        self, frame_bgr: np.ndarray, box_xywh: BoxXYWH | tuple[float, float, float, float]
    ) -> None:
        """Start tracking the object in `box_xywh` (pixels, top-left + size) of this frame."""
        frame = check_frame(frame_bgr)
        box = check_box(box_xywh, frame.shape[:2])
        self._center = np.array([box.x + box.w / 2.0, box.y + box.h / 2.0])
        self._size = np.array([box.w, box.h])
        self._channel_mean = tuple(float(v) for v in frame.reshape(-1, 3).mean(axis=0))
        self._s_z0 = float(round(self._context_size(box.w, box.h)))
        crop_affine(frame, tuple(self._center), self._s_z0, self.template_px, self._channel_mean, self._z_buf)
        z = (
            torch.from_numpy(self._z_buf)
            .permute(2, 0, 1)
            .unsqueeze(0)
            .to(device=self.device, dtype=self.dtype)
        )
        if hasattr(self.model, "set_inference_gumbel"):
            self.model.set_inference_gumbel(self.gumbel_seed)
        with torch.inference_mode(), self._autocast():
            self._zf = self.model.template_features(z)
            template_map = getattr(self._zf, "zf", None)
        self._template_vec = None
        backbone = getattr(self.model, "backbone", None)
        if template_map is not None and hasattr(backbone, "FEATURE_OFFSET_PX"):
            vec = template_map[0].float().cpu().numpy()
            self._template_vec = vec.ravel() / max(float(np.linalg.norm(vec)), 1e-12)
            core = vec[:, 1:-1, 1:-1].ravel()  # the target without the outer ring of context cells
            self._template_core = core / max(float(np.linalg.norm(core)), 1e-12)
            self._template_cells = vec.shape[-1]
            self._feature_offset_px = float(backbone.FEATURE_OFFSET_PX)
            self._feature_stride_px = float(backbone.FEATURE_STRIDE_PX)
        self._frame_hw = frame.shape[:2]
        self._frame_index = 0
        self.last_raw_score = math.nan
        self._size_gain = np.ones(2)
        if self.config.size_calibration > 0:
            self._size_gain = self._calibrate_size(frame) ** -self.config.size_calibration

    def _calibrate_size(self, frame: np.ndarray) -> np.ndarray:
        """The head's (w, h) on the selected box's own frame over the box's (w, h): how far it reads this target
        large or small (1 where it does not, within SIZE_BIAS_RANGE; 1 on a non-finite output)."""
        s_x = self._s_z0 * self.search_px / self.template_px
        scale_z = self.template_px / self._s_z0
        loc, cls1, cls2, _ = self._forward(frame, (self._center[0], self._center[1]), s_x, self._x_buf,
                                           self._x_tensor)
        if not _finite(loc, cls1, cls2):
            return np.ones(2)
        _, _, score, (_, _, pred_w, pred_h) = self._decode(loc, cls1, cls2)
        w, h = self._size * scale_z
        best = self._best_cell(score, self._size_penalty(pred_w, pred_h, w, h))
        bias = np.array([pred_w[best] / w, pred_h[best] / h])
        if not np.isfinite(bias).all():
            return np.ones(2)
        return np.clip(bias, *SIZE_BIAS_RANGE)

    def warm_up(self, frame_hw: tuple[int, int], tracks: int = 3) -> None:
        """Run initialize, `tracks` steps and a search on a throwaway frame of `frame_hw` (height, width), then
        forget it (tracker/warmup.py: the first calls of a fresh model build their kernels)."""
        frame, box = exercise(self, frame_hw, tracks)
        self.search(frame, box.center, (box.w, box.h), crop_scale=2.0)
        self._zf = None
        self._frame_hw = None
        self._template_vec = None
        self._search_map = None
        self._frame_index = 0

    def track(self, frame_bgr: np.ndarray, timestamp_s: float | None = None) -> TrackResult:
        """Locate the target in the next frame. A non-finite network output gives ok=False and box=None."""
        if self._zf is None or self._frame_hw is None:
            raise TrackerError("sgdvit: track() called before initialize()")
        frame = check_frame(frame_bgr, self._frame_hw)
        self._frame_index += 1
        height, width = self._frame_hw
        w, h = float(self._size[0]), float(self._size[1])
        if w * h > self.config.large_target_frac * width * height:
            s_z = self._s_z0
        else:
            s_z = self._context_size(w, h)
        scale_z = self.template_px / s_z
        s_x = s_z * self.search_px / self.template_px
        loc, cls1, cls2, self._search_map = self._forward(frame, (self._center[0], self._center[1]), s_x,
                                                          self._x_buf, self._x_tensor)
        if not _finite(loc, cls1, cls2):
            logger.warning("frame %d: non-finite network output; reporting a failed frame", self._frame_index)
            return TrackResult(
                None, 0.0, self._frame_index, timestamp_s, ok=False, reason="non-finite network output"
            )
        return self._postprocess(loc, cls1, cls2, scale_z, timestamp_s)

    def _forward(
        self, frame: np.ndarray, center_xy: tuple[float, float], s_x: float, x_buf: np.ndarray,
        x_tensor: torch.Tensor,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """One search crop of side s_x around center_xy through the network, in the given crop buffers:
        (loc, cls1, cls2) as numpy, and the backbone search map for the template check (None without one)."""
        crop_affine(frame, center_xy, s_x, self.search_px, self._channel_mean, x_buf)
        x_tensor.copy_(torch.from_numpy(x_buf).permute(2, 0, 1).unsqueeze(0))
        verify = self._template_vec is not None
        with torch.inference_mode(), self._autocast():
            extra = {"return_search_features": True} if verify else {}
            out = self.model.track_features(self._zf, x_tensor, **extra)
            loc = out["loc"][0].float().cpu().numpy()
            cls1 = out["cls1"][0].float().cpu().numpy()
            cls2 = out["cls2"][0].float().cpu().numpy()
            search_map = out["search_features"][0].numpy() if verify else None
        return loc, cls1, cls2, search_map

    def _decode(
        self, loc: np.ndarray, cls1: np.ndarray, cls2: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """Per cell: foreground probability, cls2 logit, fused score and the box (cx, cy, w, h) in crop pixels
        relative to the crop centre."""
        n = loc.shape[-1]
        if n != self._grid_n:
            self._prepare_grid(n)
        cfg = self.config
        logits = cls1.reshape(2, -1)
        logits = logits - logits.max(axis=0, keepdims=True)
        e = np.exp(logits)
        p_fg = e[1] / e.sum(axis=0)
        logit2 = cls2.reshape(-1)
        score = (p_fg * cfg.cls1_weight + logit2 * cfg.cls2_weight) / 2.0
        half = self.search_px // 2
        d = np.clip(loc.reshape(4, -1), -LOC_CLAMP, LOC_CLAMP)
        l, r, t, b = np.arctanh(d) * half
        gw, gh = self._size_gain
        return p_fg, logit2, score, (self._cell_x + (r - l) / 2.0, self._cell_y + (b - t) / 2.0, (l + r) * gw,
                                     (t + b) * gh)

    def _size_penalty(self, pred_w: np.ndarray, pred_h: np.ndarray, w: float, h: float) -> np.ndarray:
        """The reference's scale/ratio-change penalty of each cell's box against a (w, h) box (crop pixels)."""
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            s_c = _change(_sz(pred_w, pred_h) / _sz(w, h))
            r_c = _change((w / h) / (pred_w / pred_h))
            penalty = np.exp(-(r_c * s_c - 1.0) * self.config.penalty_k)
        return np.where(np.isfinite(penalty), penalty, 0.0)  # degenerate (<= 0 size) cells are never picked

    def _best_cell(self, score: np.ndarray, penalty: np.ndarray) -> int:
        """The reference's choice of cell: the penalised score blended with the cosine window."""
        wi = self.config.window_influence
        return int(np.argmax(penalty * score * (1.0 - wi) + self._window * wi))

    @staticmethod
    def _confidence(p_fg: float, logit2: float) -> float:
        return 0.5 * (float(p_fg) + 1.0 / (1.0 + math.exp(-float(np.clip(logit2, -60, 60)))))

    def _postprocess(
        self, loc: np.ndarray, cls1: np.ndarray, cls2: np.ndarray, scale_z: float, timestamp_s: float | None
    ) -> TrackResult:
        cfg = self.config
        p_fg, logit2, score, (pred_cx, pred_cy, pred_w, pred_h) = self._decode(loc, cls1, cls2)
        penalty = self._size_penalty(pred_w, pred_h, self._size[0] * scale_z, self._size[1] * scale_z)
        best = self._best_cell(score, penalty)

        lr = float(penalty[best] * score[best] * cfg.lr)
        cx = pred_cx[best] / scale_z + self._center[0]
        cy = pred_cy[best] / scale_z + self._center[1]
        new_w = self._size[0] * (1 - lr) + pred_w[best] / scale_z * lr
        new_h = self._size[1] * (1 - lr) + pred_h[best] / scale_z * lr
        height, width = self._frame_hw  # type: ignore[misc]
        cx = float(np.clip(cx, 0, width))
        cy = float(np.clip(cy, 0, height))
        new_w = float(np.clip(new_w, cfg.min_size_px, width))
        new_h = float(np.clip(new_h, cfg.min_size_px, height))
        if not all(math.isfinite(v) for v in (cx, cy, new_w, new_h)):
            return TrackResult(None, 0.0, self._frame_index, timestamp_s, ok=False, reason="non-finite box")
        self._center = np.array([cx, cy])
        self._size = np.array([new_w, new_h])
        self.last_raw_score = float(score[best])
        confidence = self._confidence(p_fg[best], logit2[best])
        box = BoxXYWH(cx - new_w / 2.0, cy - new_h / 2.0, new_w, new_h)
        verification = self._verification(self._search_map, pred_cx[best], pred_cy[best], cfg.verify_slack_cells)
        self.last_confidence = confidence
        if cfg.verify_gate and math.isfinite(verification):
            gate = (verification - cfg.verify_low) / (cfg.verify_high - cfg.verify_low)
            confidence *= min(1.0, max(0.0, gate))
        return TrackResult(box, confidence, self._frame_index, timestamp_s, verification=verification)

    def _verification(self, xf: np.ndarray | None, dx_px: float, dy_px: float, slack_cells: int = 0,
                      core: bool = False) -> float:
        """Cosine similarity of the search features under the new box centre (a template-sized window) to the
        first frame's template features: high on the selected target, low on a distractor or background.
        With `slack_cells`, the best over the window shifted by up to that many feature cells (alignment); with
        `core`, on the central cells only (the outer ring, mostly the template's context, left out)."""
        if xf is None or self._template_vec is None:
            return math.nan
        k = self._template_cells
        template, inner = (self._template_core, 1) if core else (self._template_vec, 0)
        n = xf.shape[-1]
        half = self.search_px // 2

        def start(offset_px: float) -> int:
            cell = (half + offset_px - self._feature_offset_px) / self._feature_stride_px
            return int(np.clip(round(cell - (k - 1) / 2.0), 0, n - k))

        c0, r0 = start(float(dx_px)), start(float(dy_px))
        best = math.nan
        for r in sorted({int(np.clip(r0 + d, 0, n - k)) for d in range(-slack_cells, slack_cells + 1)}):
            for c in sorted({int(np.clip(c0 + d, 0, n - k)) for d in range(-slack_cells, slack_cells + 1)}):
                window = xf[:, r + inner:r + k - inner, c + inner:c + k - inner].ravel()
                norm = float(np.linalg.norm(window))
                if math.isfinite(norm) and norm > 1e-12:
                    value = float(np.dot(window, template) / norm)
                    if math.isnan(best) or value > best:
                        best = value
        return best

    # -- re-acquisition (tracker/reacquire.py) -----------------------------------------------------------------
    def search(
        self,
        frame_bgr: np.ndarray,
        center_xy: tuple[float, float],
        target_wh: tuple[float, float],
        crop_scale: float = 1.0,
        top_k: int = 3,
        slack_cells: int = 1,
    ) -> list[SearchHit]:
        """Look for the initial template in one search crop around `center_xy`, sized for a target of
        `target_wh` (times `crop_scale`), without touching the tracking state: it may run on another thread while
        track() runs (its own crop buffers and search map), not while initialize() or resume() does.

        Returns up to `top_k` candidates, best penalised score first, at least two score cells apart; no cosine
        window (the target may be anywhere in the crop); the template check is the best within `slack_cells`
        feature cells of the candidate (a fresh detection is not aligned to the feature grid as a tracked box is).
        Empty on a non-finite network output."""
        if self._zf is None or self._frame_hw is None:
            raise TrackerError("sgdvit: search() called before initialize()")
        frame = check_frame(frame_bgr, self._frame_hw)
        w, h = float(target_wh[0]), float(target_wh[1])
        s_x = self.search_crop_px((w, h), crop_scale)
        scale_z = self.search_px / s_x
        loc, cls1, cls2, xf = self._forward(frame, (float(center_xy[0]), float(center_xy[1])), s_x,
                                            self._search_x_buf, self._search_x_tensor)
        if not _finite(loc, cls1, cls2):
            return []
        p_fg, logit2, score, (pred_cx, pred_cy, pred_w, pred_h) = self._decode(loc, cls1, cls2)
        pscore = self._size_penalty(pred_w, pred_h, w * scale_z, h * scale_z) * score
        n = self._grid_n
        rows, cols = np.divmod(np.arange(n * n), n)
        height, width = self._frame_hw
        hits: list[SearchHit] = []
        for _ in range(top_k):
            best = int(np.argmax(pscore))
            if not np.isfinite(pscore[best]) or pscore[best] <= -np.inf:
                break
            pscore = np.where((np.abs(rows - rows[best]) <= 1) & (np.abs(cols - cols[best]) <= 1), -np.inf, pscore)
            cx = float(np.clip(pred_cx[best] / scale_z + center_xy[0], 0, width))
            cy = float(np.clip(pred_cy[best] / scale_z + center_xy[1], 0, height))
            bw = float(np.clip(pred_w[best] / scale_z, self.config.min_size_px, width))
            bh = float(np.clip(pred_h[best] / scale_z, self.config.min_size_px, height))
            if not all(math.isfinite(v) for v in (cx, cy, bw, bh)):
                continue
            hits.append(SearchHit(BoxXYWH(cx - bw / 2, cy - bh / 2, bw, bh), self._confidence(p_fg[best], logit2[best]),
                                  self._verification(xf, pred_cx[best], pred_cy[best], slack_cells),
                                  self._verification(xf, pred_cx[best], pred_cy[best], slack_cells, core=True)))
        return hits

    def search_crop_px(self, target_wh: tuple[float, float], crop_scale: float = 1.0) -> float:
        """Side in frame pixels of the search crop for a target of `target_wh` (as track() uses), times crop_scale."""
        w, h = float(target_wh[0]), float(target_wh[1])
        if not (w > 0 and h > 0 and crop_scale > 0):
            raise TrackerError(f"search: target_wh={target_wh} and crop_scale={crop_scale} must be > 0")
        return self._context_size(w, h) * self.search_px / self.template_px * crop_scale

    def resume(self, frame_bgr: np.ndarray, box_xywh: BoxXYWH | tuple[float, float, float, float]) -> None:
        """Go on tracking from `box_xywh` in this frame with the ORIGINAL template (re-acquisition): only the
        search state (centre, size) is reset; the template, its features and the frame count are kept."""
        if self._zf is None or self._frame_hw is None:
            raise TrackerError("sgdvit: resume() called before initialize()")
        frame = check_frame(frame_bgr, self._frame_hw)
        box = check_box(box_xywh, frame.shape[:2])
        self._center = np.array([box.x + box.w / 2.0, box.y + box.h / 2.0])
        self._size = np.array([box.w, box.h])
        self.last_raw_score = math.nan

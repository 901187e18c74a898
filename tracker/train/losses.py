"""SGDViT training losses: balanced cross-entropy on cls1, BCE on the soft cls2 map, weighted IoU loss on loc.

Total = loc_weight * IoU + cls_weight * (CE + BCE) with the reference weights 2.4 and 1.0 (SGDVIT_FACTS s.3).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from tracker.train.labels import GRID_OFFSET_PX, GRID_STRIDE_PX, HALF_SEARCH_PX, OUTPUT_SIZE
from tracker.types import TrackerError


@dataclass(frozen=True)
class LossWeights:
    """Weights of the three terms (reference values)."""

    loc: float = 2.4
    cls1: float = 1.0
    cls2: float = 1.0
    loc_l1: float = 0.0  # not in the reference: L1 on the tanh-encoded loc at IoU-weighted cells (see below)
    log_size: float = 0.0  # not in the reference: |log w/w*| + |log h/h*| of the decoded boxes (see below)


def balanced_cross_entropy(cls1_logits: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """0.5 * mean NLL over positives + 0.5 * mean NLL over sampled negatives; other labels are ignored.

    cls1_logits [B, 2, H, W] (channels bg, fg), label [B, H, W] with 1 / 0 / negative = ignore.
    """
    logp = F.log_softmax(cls1_logits.float(), dim=1)
    logp = logp.permute(0, 2, 3, 1).reshape(-1, 2)
    flat = label.reshape(-1)
    total = logp.new_zeros(())
    for cls in (1, 0):
        sel = flat == cls
        if bool(sel.any()):
            total = total + 0.5 * (-logp[sel, cls]).mean()
    return total


def soft_bce(cls2_logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """BCE-with-logits against the soft centre map, mean over all cells."""
    return F.binary_cross_entropy_with_logits(cls2_logits.float().reshape(target.shape), target.float())


def _atanh_clamped(x: torch.Tensor) -> torch.Tensor:
    # values outside (-1, 1) are replaced by +-0.99 (no gradient through them), as the reference decoder does
    x = torch.where(x <= -1, torch.full_like(x, -0.99), x)
    x = torch.where(x >= 1, torch.full_like(x, 0.99), x)
    return 0.5 * (torch.log1p(x) - torch.log1p(-x))


def decode_boxes(loc: torch.Tensor) -> torch.Tensor:
    """[B, 4, H, W] tanh-encoded (l, r, t, b) -> [B, 4, H, W] boxes (x1, y1, x2, y2) in crop pixels."""
    d = _atanh_clamped(loc.float()) * HALF_SEARCH_PX
    n = loc.shape[-1]
    centres = GRID_OFFSET_PX + GRID_STRIDE_PX * torch.arange(n, dtype=d.dtype, device=d.device)
    gx = centres.view(1, 1, n).expand(1, n, n)
    gy = centres.view(1, n, 1).expand(1, n, n)
    return torch.stack([gx - d[:, 0], gy - d[:, 2], gx + d[:, 1], gy + d[:, 3]], dim=1)


def iou_boxes(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """IoU of (x1, y1, x2, y2) boxes along dim 1; degenerate boxes count as empty."""
    iw = (torch.minimum(a[:, 2], b[:, 2]) - torch.maximum(a[:, 0], b[:, 0])).clamp(min=0)
    ih = (torch.minimum(a[:, 3], b[:, 3]) - torch.maximum(a[:, 1], b[:, 1])).clamp(min=0)
    inter = iw * ih
    area_a = (a[:, 2] - a[:, 0]).clamp(min=0) * (a[:, 3] - a[:, 1]).clamp(min=0)
    area_b = (b[:, 2] - b[:, 0]).clamp(min=0) * (b[:, 3] - b[:, 1]).clamp(min=0)
    return inter / (area_a + area_b - inter + eps)


def _weighted_mean(values: torch.Tensor, weight: torch.Tensor, pred: torch.Tensor) -> torch.Tensor:
    """sum w * values / sum w over the batch's cells; 0 (still attached to `pred`'s graph) when every w is 0."""
    w = weight.float().reshape(values.shape)
    denom = w.sum()
    if float(denom) <= 0:
        return (pred.float() * 0).sum()
    return (w * values).sum() / denom


def weighted_iou_loss(loc_pred: torch.Tensor, loc_label: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """sum w * (1 - IoU) / sum w over the batch (0 when every weight is 0)."""
    iou = iou_boxes(decode_boxes(loc_pred), decode_boxes(loc_label))
    return _weighted_mean(1.0 - iou, weight, loc_pred)


def weighted_loc_l1(loc_pred: torch.Tensor, loc_label: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """sum w * |loc - label|_1 / sum w on the raw (tanh-encoded) outputs.

    Unlike 1 - IoU this has a gradient everywhere: when training from scratch the raw loc outputs leave
    (-1, 1), where the reference decoder clamps them (no gradient) and the boxes invert (IoU 0, no gradient),
    and the regression dies. This term pulls them back.
    """
    w = weight.float().unsqueeze(1)
    denom = w.sum() * loc_pred.shape[1]
    if float(denom) <= 0:
        return (loc_pred.float() * 0).sum()
    return (w * (loc_pred.float() - loc_label.float()).abs()).sum() / denom


def weighted_log_size_loss(loc_pred: torch.Tensor, loc_label: torch.Tensor, weight: torch.Tensor,
                           min_px: float = 1.0) -> torch.Tensor:
    """sum w * (|log(w_pred / w_label)| + |log(h_pred / h_label)|) / sum w over the decoded boxes.

    1 - IoU changes little when only the size is off (a box 1.2x too wide still has IoU 0.83), so a head can
    settle on echoing the size that the crop assumes; this term is scale-free and says by how much the size is
    wrong, the same for a 10 px and a 100 px target (docs/training.md § The box's size). Sides are clamped to
    `min_px` so that an inverted box has a finite, large loss.
    """
    pred, label = decode_boxes(loc_pred), decode_boxes(loc_label)
    w_p = (pred[:, 2] - pred[:, 0]).clamp(min=min_px)
    h_p = (pred[:, 3] - pred[:, 1]).clamp(min=min_px)
    w_l = (label[:, 2] - label[:, 0]).clamp(min=min_px)
    h_l = (label[:, 3] - label[:, 1]).clamp(min=min_px)
    err = (torch.log(w_p) - torch.log(w_l)).abs() + (torch.log(h_p) - torch.log(h_l)).abs()
    return _weighted_mean(err, weight, loc_pred)


def sgdvit_loss(outputs: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
                weights: LossWeights = LossWeights()) -> dict[str, torch.Tensor]:
    """All terms and the total for model outputs (loc, cls1, cls2) and a collated label batch."""
    if outputs["loc"].shape[-1] != OUTPUT_SIZE:
        raise TrackerError(f"loc output must be [B, 4, 11, 11]; got {tuple(outputs['loc'].shape)}")
    ce = balanced_cross_entropy(outputs["cls1"], batch["label_cls1"])
    bce = soft_bce(outputs["cls2"], batch["label_cls2"])
    iou = weighted_iou_loss(outputs["loc"], batch["label_loc"], batch["label_loc_weight"])
    total = weights.loc * iou + weights.cls1 * ce + weights.cls2 * bce
    terms = {"total": total, "cls1": ce, "cls2": bce, "iou": iou}
    if weights.loc_l1:
        l1 = weighted_loc_l1(outputs["loc"], batch["label_loc"], batch["label_loc_weight"])
        terms["total"] = total + weights.loc_l1 * l1
        terms["loc_l1"] = l1
    if weights.log_size:
        ls = weighted_log_size_loss(outputs["loc"], batch["label_loc"], batch["label_loc_weight"])
        terms["total"] = terms["total"] + weights.log_size * ls
        terms["log_size"] = ls
    return terms

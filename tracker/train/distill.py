"""Distillation from NanoTrack v2: the teacher sees the same template crop and the central 255 px of the
student's 287 px search crop (NanoTrack's own scale), and its score map and per-cell boxes become a second
target beside the ground truth. Both grids have a 16 px stride and line up exactly (student cell k = teacher
cell k + 3), so the map is a slice, not a resampling; see docs/training.md § Teacher.
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F

from tracker.model.nanotrack import (
    TEACHER_OUTPUT_CELLS,
    TEACHER_SEARCH_PX,
    TEACHER_STRIDE_PX,
    decode,
    load_teacher,
)
from tracker.train.augmentation import SEARCH_SIZE_PX
from tracker.train.labels import GRID_OFFSET_PX, GRID_STRIDE_PX, OUTPUT_SIZE
from tracker.train.losses import decode_boxes, iou_boxes
from tracker.types import TrackerError

CROP_OFFSET_PX = (SEARCH_SIZE_PX - TEACHER_SEARCH_PX) // 2  # the teacher's crop inside the student's: 16 px
# the teacher's cell k sits at student-crop pixel CROP_OFFSET + 255 // 2 - 8 * 16 + 16 k = 15 + 16 k
TEACHER_FIRST_CELL_PX = CROP_OFFSET_PX + TEACHER_SEARCH_PX // 2 - (TEACHER_OUTPUT_CELLS // 2) * TEACHER_STRIDE_PX
CELL_SHIFT = (GRID_OFFSET_PX - TEACHER_FIRST_CELL_PX) // TEACHER_STRIDE_PX  # 3
if GRID_STRIDE_PX != TEACHER_STRIDE_PX or (GRID_OFFSET_PX - TEACHER_FIRST_CELL_PX) % TEACHER_STRIDE_PX:
    raise TrackerError("student and teacher grids do not line up")  # pragma: no cover - a constant check


class Teacher:
    """NanoTrack v2 on the training batch: per student cell its foreground probability and box."""

    def __init__(self, checkpoint: str | Path, device: torch.device | str = "cpu") -> None:
        self.model = load_teacher(checkpoint).to(device)
        self.checkpoint = str(checkpoint)

    @torch.no_grad()
    def targets(self, template: torch.Tensor, search: torch.Tensor) -> dict[str, torch.Tensor]:
        """template [B,3,127,127], search [B,3,287,287] (raw BGR 0..255) ->
        teacher_p [B,11,11], teacher_boxes [B,4,11,11] (x1, y1, x2, y2 in student-crop pixels),
        teacher_best_box [B,4] and teacher_best_p [B] (the cell of highest probability over the whole map)."""
        if search.shape[-1] != SEARCH_SIZE_PX:
            raise TrackerError(f"teacher: search crops must be {SEARCH_SIZE_PX} px; got {tuple(search.shape)}")
        a, b = CROP_OFFSET_PX, CROP_OFFSET_PX + TEACHER_SEARCH_PX
        cls, loc = self.model(template.float(), search[:, :, a:b, a:b].float())
        p, boxes = decode(cls, loc)  # [B, 256], [B, 256, 4] in teacher-crop pixels
        boxes = boxes + CROP_OFFSET_PX
        n = TEACHER_OUTPUT_CELLS
        best = p.argmax(dim=1)
        idx = torch.arange(p.shape[0], device=p.device)
        lo, hi = CELL_SHIFT, CELL_SHIFT + OUTPUT_SIZE
        p_map = p.reshape(-1, n, n)[:, lo:hi, lo:hi]
        box_map = boxes.reshape(-1, n, n, 4)[:, lo:hi, lo:hi].permute(0, 3, 1, 2)
        return {"teacher_p": p_map.contiguous(), "teacher_boxes": box_map.contiguous(),
                "teacher_best_box": boxes[idx, best], "teacher_best_p": p[idx, best]}


def distill_loss(outputs: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], targets: dict[str, torch.Tensor],
                 map_weight: float, box_weight: float, agree_iou: float) -> dict[str, torch.Tensor]:
    """The two distillation terms and their weighted sum (batch["box"]: the ground truth, x1 y1 x2 y2 in crop px):
    - distill_map: BCE of the student's cls1 foreground logit (fg - bg) against the teacher's probability,
      every cell of every pair (negatives included: the teacher says where nothing is);
    - distill_box: sum w (1 - IoU(student box, teacher box)) / sum w over cells, w = the teacher's probability
      there, on positive pairs whose teacher box overlaps the ground truth by >= agree_iou (a teacher that
      lost the target teaches nothing about its size)."""
    cls1 = outputs["cls1"].float()
    logit = cls1[:, 1] - cls1[:, 0]
    m = F.binary_cross_entropy_with_logits(logit, targets["teacher_p"].float())
    agree = iou_boxes(targets["teacher_best_box"].unsqueeze(-1), batch["box"].float().unsqueeze(-1))
    ok = (agree.squeeze(-1) >= agree_iou) & ~batch["negative"].bool()
    w = targets["teacher_p"].float() * ok.float().view(-1, 1, 1)
    iou = iou_boxes(decode_boxes(outputs["loc"]), targets["teacher_boxes"].float())
    denom = w.sum()
    box = (w * (1.0 - iou)).sum() / denom if float(denom) > 0 else (outputs["loc"].float() * 0).sum()
    return {"distill_map": m, "distill_box": box, "distill": map_weight * m + box_weight * box,
            "teacher_agree": ok.float().mean()}

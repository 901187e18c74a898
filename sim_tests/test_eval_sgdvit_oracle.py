"""End-to-end geometry check of SGDViTTracker on a real sequence with an oracle network.

The oracle sees the ground truth and writes the score / box maps a perfect network would produce for the crop
the tracker asked for. If crop placement, cell grid, box decode or the back-projection to the frame were off,
the OPE numbers would drop far below 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from tracker.eval.datasets import load_dataset
from tracker.eval.metrics import score_sequence
from tracker.eval.runner import run_sequence
from tracker.inference import SGDViTTracker


class OracleNet(nn.Module):
    def __init__(self, gt: np.ndarray) -> None:
        super().__init__()
        self.p = nn.Parameter(torch.ones(1))
        self.gt = gt
        self.tracker: SGDViTTracker | None = None

    def template_features(self, z: torch.Tensor) -> torch.Tensor:
        return z[:, :, :1, :1]

    def track_features(self, zf: torch.Tensor, x: torch.Tensor) -> dict[str, torch.Tensor]:
        t = self.tracker
        assert t is not None
        gx, gy, gw, gh = self.gt[t._frame_index]
        w, h = t._size
        pad = 0.5 * (w + h)
        scale_z = 127 / math.sqrt((w + pad) * (h + pad))
        # GT box in search-crop pixels (crop centre = 143)
        cx = (gx + gw / 2 - t._center[0]) * scale_z + 143
        cy = (gy + gh / 2 - t._center[1]) * scale_z + 143
        bw, bh = gw * scale_z, gh * scale_z
        cells = 63 + 16 * np.arange(11)
        cell_x, cell_y = np.meshgrid(cells, cells)  # [i, j]: x from column j
        dist = np.array(
            [cell_x - (cx - bw / 2), (cx + bw / 2) - cell_x, cell_y - (cy - bh / 2), (cy + bh / 2) - cell_y]
        )
        loc = np.tanh(dist / 143)
        i = int(np.clip(round((cy - 63) / 16), 0, 10))
        j = int(np.clip(round((cx - 63) / 16), 0, 10))
        cls1 = np.zeros((2, 11, 11))
        cls1[1, i, j] = 10.0
        cls2 = np.full((1, 11, 11), -6.0)
        cls2[0, i, j] = 6.0
        as_t = lambda a: torch.tensor(a[None], dtype=torch.float32)
        return {"loc": as_t(loc), "cls1": as_t(cls1), "cls2": as_t(cls2)}


@pytest.mark.shared
def test_oracle_network_tracks_a_real_sequence_almost_perfectly(shared):
    seqs = {s.name: s for s in load_dataset(shared("data/sequences"))}
    seq = seqs["uav123_10fps_person12_1"]
    net = OracleNet(seq.gt)
    tracker = SGDViTTracker(model=net, precision="fp32")
    net.tracker = tracker
    run = run_sequence(tracker, seq)
    scores = score_sequence(seq.gt, run.boxes)
    assert run.n_failed == 0
    assert scores.precision_20px > 0.97
    # 20/21 = 0.952 is the ceiling (no IoU exceeds the threshold 1.0); the measured value is 0.952
    assert scores.success_auc > 0.9
    assert np.nanmedian(run.scores) > 0.99

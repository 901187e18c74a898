"""The lost-target analysis helpers: the background-patch init box and the target occluder."""

from __future__ import annotations

import numpy as np

from tracker.eval.lost_target import _occlude, wrong_box
from tracker.eval.metrics import iou


def test_wrong_box_keeps_size_and_avoids_the_target():
    gt = np.array([100.0, 50.0, 40.0, 80.0])
    box = wrong_box(gt, (640, 360))
    assert box[2:] == (40.0, 80.0)
    assert iou(gt[None], np.array([box]))[0] == 0.0
    assert 0 <= box[0] <= 600 and 0 <= box[1] <= 280


def test_wrong_box_for_a_big_central_target_still_lies_in_the_frame():
    gt = np.array([250.0, 100.0, 140.0, 160.0])
    x, y, w, h = wrong_box(gt, (640, 360))
    assert 0 <= x and x + w <= 640 and 0 <= y and y + h <= 360


def test_occlude_fills_the_grown_box_with_the_mean_colour():
    frame = np.zeros((50, 50, 3), np.uint8)
    frame[:, :25] = 200
    out = _occlude(frame, np.array([20.0, 20.0, 10.0, 10.0]))
    assert (out[25, 25] == 100).all() and (out[0, 0] == 200).all() and out is not frame
    assert _occlude(frame, np.array([np.nan] * 4)) is frame


def test_roc_cli_on_a_tiny_dataset(tmp_path, capsys):
    import json

    import cv2
    import torch

    from tracker.checkpoint import save
    from tracker.eval.lost_target import main
    from tracker.model import build_sgdvit

    for name in ("a", "b"):
        (tmp_path / "d" / name / "img").mkdir(parents=True)
        for k in range(14):
            frame = np.full((120, 160, 3), 90, np.uint8)
            frame[40:70, 50 + k:80 + k] = 240
            cv2.imwrite(str(tmp_path / "d" / name / "img" / f"{k + 1:04d}.jpg"), frame)
        (tmp_path / "d" / name / "groundtruth_rect.txt").write_text("".join(f"{50 + k},40,30,30\n" for k in range(14)))
    torch.manual_seed(0)
    ckpt = save(build_sgdvit("tiny"), tmp_path / "t.safetensors")
    out = tmp_path / "roc.json"
    rc = main(["--dataset", str(tmp_path / "d"), "--sequence", "a", "--tracker", "sgdvit", "--checkpoint", str(ckpt),
               "--precision", "fp32", "--roc", "--json", str(out)])
    assert rc == 0
    row = json.loads(out.read_text())["sgdvit"]
    assert row["off_target_frames"] >= 3  # the hidden-target frames count as lost
    assert "AUC verif" in capsys.readouterr().out
    assert main(["--dataset", str(tmp_path / "d"), "--sequence", "zz", "--roc"]) == 1

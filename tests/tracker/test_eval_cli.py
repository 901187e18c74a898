"""`followme eval` end to end on a tiny fake dataset: SGDViT (tiny checkpoint) and MIL, files and JSON."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from tracker.eval.cli import main
from tracker.eval.runner import write_boxes


def _dataset(root, n=5):
    for name, dx in (("left", 2), ("right", -2)):
        img = root / name / "img"
        img.mkdir(parents=True)
        for k in range(n):
            frame = np.random.default_rng(0).integers(90, 110, (120, 160, 3), dtype=np.uint8)
            frame[40:70, 60 + dx * k : 90 + dx * k] = 255
            cv2.imwrite(str(img / f"{k + 1:04d}.jpg"), frame)
        gt = "".join(f"{60 + dx * k},40,30,30\n" for k in range(n - 1)) + "NaN,NaN,NaN,NaN\n"
        (root / name / "groundtruth_rect.txt").write_text(gt)
    return root


def test_eval_cli_sgdvit_and_mil(tmp_path, capsys):
    from tracker.checkpoint import save
    from tracker.model import build_sgdvit

    torch.manual_seed(0)
    ckpt = save(build_sgdvit("tiny"), tmp_path / "tiny.safetensors")
    data = _dataset(tmp_path / "fake")
    out = tmp_path / "out"
    rc = main(
        [
            "--dataset",
            str(data),
            "--tracker",
            "sgdvit",
            "--tracker",
            "mil",
            "--checkpoint",
            str(ckpt),
            "--precision",
            "fp32",
            "--sgdvit-param",
            "window_influence=0.42",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["trackers"]) == {"SGDViT", "MIL"}
    hp = summary["config"]["sgdvit_hyperparameters"]
    assert hp["window_influence"] == 0.42 and hp["penalty_k"] == 0.08
    for label in ("SGDViT", "MIL"):
        t = summary["trackers"][label]
        assert set(t["sequences"]) == {"left", "right"}
        assert 0.0 <= t["success_auc"] <= 1.0 and t["fps"] > 0
        lines = (out / "results" / "fake" / label / "left.txt").read_text().splitlines()
        assert len(lines) == 5 and lines[0] == "60,40,30,30"
    # the NaN GT frame is a precision hit under the toolkit's rule, so precision >= 1/5 for every tracker
    assert summary["trackers"]["MIL"]["sequences"]["left"]["precision"] >= 0.2
    assert (out / "success_plot.png").is_file() and (out / "precision_plot.png").is_file()
    assert "SGDViT" in capsys.readouterr().out


def test_eval_cli_errors_name_the_problem(tmp_path, capsys):
    assert main(["--dataset", str(tmp_path / "missing"), "--tracker", "mil", "--no-progress"]) == 1
    assert "dataset folder not found" in capsys.readouterr().err
    data = _dataset(tmp_path / "fake")
    assert main(["--dataset", str(data), "--tracker", "mil", "--sequence", "nope", "--no-progress"]) == 1
    assert "no sequence named nope" in capsys.readouterr().err
    assert main(["--dataset", str(data), "--tracker", "mil", "--workers", "0"]) == 2
    assert (
        main(
            ["--dataset", str(data), "--tracker", "sgdvit", "--sgdvit-param", "penalty_k=99", "--no-progress"]
        )
        == 1
    )
    assert "penalty_k=99 is out of range" in capsys.readouterr().err
    assert main(["--dataset", str(data), "--sgdvit-param", "lr", "--no-progress"]) == 1
    gt = data / "left" / "groundtruth_rect.txt"
    gt.write_text("NaN,NaN,NaN,NaN\n" + "".join(gt.read_text().splitlines(keepends=True)[1:]))
    capsys.readouterr()
    assert main(["--dataset", str(data), "--tracker", "mil", "--no-progress"]) == 1
    assert "sequence left, frame 1 (0001.jpg)" in capsys.readouterr().err


def test_write_boxes_marks_failed_frames(tmp_path):
    p = tmp_path / "r.txt"
    write_boxes(p, np.array([[1.5, 2.0, 3.25, 4.0], [np.nan] * 4]))
    assert p.read_text().splitlines() == ["1.5,2,3.25,4", "nan,nan,nan,nan"]


def test_eval_cli_gumbel_seed_reaches_the_tracker(tmp_path):
    from tracker.eval.cli import build_parser, specs_from_args

    args = build_parser().parse_args(["--dataset", str(tmp_path), "--sgdvit-gumbel-seed", "7"])
    (spec,) = specs_from_args(args)
    assert spec.kwargs["gumbel_seed"] == 7
    args = build_parser().parse_args(["--dataset", str(tmp_path)])
    assert "gumbel_seed" not in specs_from_args(args)[0].kwargs


def test_sgdvit_params_keep_integers_for_the_keys_that_take_them() -> None:
    from tracker.config import SGDViTTrackerConfig
    from tracker.eval.cli import parse_params

    params = parse_params(["verify_slack_cells=2", "window_influence=0.35", "cls2_weight=0"])
    assert params == {"verify_slack_cells": 2, "window_influence": 0.35, "cls2_weight": 0}
    assert type(params["verify_slack_cells"]) is int and type(params["window_influence"]) is float
    assert SGDViTTrackerConfig.from_kwargs(**params).verify_slack_cells == 2
    with pytest.raises(ValueError, match="not a number"):
        parse_params(["verify_slack_cells=two"])

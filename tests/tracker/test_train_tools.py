"""`python -m tracker.train.tools synthetic-eval`: tracker hyper-parameters reach the tracker; bad ones are refused."""
from __future__ import annotations

import json

from tracker.train.tools import main


def test_synthetic_eval_with_tracker_hyperparameters(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["synthetic-eval", "--sequences", "1", "--frames", "4", "--sgdvit-param", "window_influence=0.6", "--first-seed", "500",
               "--json", str(out)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["sgdvit_params"] == ["window_influence=0.6"]
    assert [r["seed"] for r in result["sequences"]] == [500]
    assert 0.0 <= result["success_auc"] <= 1.0
    assert "synthetic success AUC" in capsys.readouterr().out


def test_synthetic_eval_refuses_an_unknown_hyperparameter(capsys):
    rc = main(["synthetic-eval", "--sequences", "1", "--frames", "4", "--sgdvit-param", "windw=0.6"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "windw" in err and "window_influence" in err


def test_tune_grid_ranks_combinations_on_validation_sequences(tmp_path, capsys):
    import cv2
    import numpy as np
    import pytest

    from tracker.checkpoint import save
    from tracker.model import build_sgdvit
    from tracker.train.tools import main, parse_grid
    from tracker.types import TrackerError

    for name in ("a", "b"):
        (tmp_path / "val" / name / "img").mkdir(parents=True)
        for k in range(3):
            frame = np.full((120, 160, 3), 100, np.uint8)
            frame[40:70, 60 + 2 * k:90 + 2 * k] = 250
            cv2.imwrite(str(tmp_path / "val" / name / "img" / f"{k + 1:04d}.jpg"), frame)
        (tmp_path / "val" / name / "groundtruth_rect.txt").write_text(
            "".join(f"{60 + 2 * k},40,30,30\n" for k in range(3)))
    ckpt = save(build_sgdvit("tiny"), tmp_path / "t.safetensors")
    out = tmp_path / "tune.json"
    rc = main(["tune", "--checkpoint", str(ckpt), "--dataset", str(tmp_path / "val"), "--sequence", "a",
               "--grid", "window_influence=0.3,0.6", "--grid", "lr=0.3", "--precision", "fp32", "--json", str(out)])
    assert rc == 0
    import json

    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 2 and rows[0]["success_auc"] >= rows[1]["success_auc"]
    assert {r["window_influence"] for r in rows} == {0.3, 0.6} and len(rows[0]["per_sequence"]) == 1
    assert "mean AUC" in capsys.readouterr().out
    with pytest.raises(TrackerError, match="KEY one of"):
        parse_grid(["bogus=1"])
    assert main(["tune", "--checkpoint", str(ckpt), "--dataset", str(tmp_path / "val"), "--sequence", "zz",
                 "--grid", "lr=0.3"]) == 2


def test_export_stores_tracking_defaults_that_the_tracker_uses(tmp_path):
    from tracker.inference import SGDViTTracker
    from tracker.train.config import config_from_dict
    from tracker.train.tools import main
    from tracker.train.trainer import Trainer

    cfg = config_from_dict({"run_dir": str(tmp_path / "run"), "variant": "tiny",
                            "data": {"pairs_per_epoch": 2, "datasets": [{"kind": "synthetic", "n_scenes": 1}]},
                            "optim": {"epochs": 1, "batch_size": 2}})
    Trainer(cfg, show_progress=False).fit()
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    out = tmp_path / "w.safetensors"
    assert main(["export", str(ckpt), str(out), "--tracking", "window_influence=0.3", "--tracking", "lr=0.5"]) == 0
    trk = SGDViTTracker(checkpoint=out, precision="fp32")
    assert trk.config.window_influence == 0.3 and trk.config.lr == 0.5 and trk.config.penalty_k == 0.08
    trk = SGDViTTracker(checkpoint=out, precision="fp32", lr=0.1)  # the caller's value wins
    assert trk.config.lr == 0.1 and trk.config.window_influence == 0.3
    assert main(["export", str(ckpt), str(out), "--tracking", "window_influence=7"]) == 2


def test_average_and_rank_checkpoints(tmp_path):
    import json

    import cv2
    import numpy as np
    import torch

    from tracker.train.config import config_from_dict
    from tracker.train.tools import main, multi_start_auc
    from tracker.train.trainer import Trainer

    cfg = config_from_dict({"run_dir": str(tmp_path / "run"), "variant": "tiny",
                            "data": {"pairs_per_epoch": 2, "datasets": [{"kind": "synthetic", "n_scenes": 1}]},
                            "optim": {"epochs": 2, "batch_size": 2}})
    Trainer(cfg, show_progress=False).fit()
    ck = tmp_path / "run" / "checkpoints"
    avg = tmp_path / "avg.pt"
    assert main(["average", str(ck / "epoch_001.pt"), str(ck / "epoch_002.pt"), "--out", str(avg)]) == 0
    a, b, m = (torch.load(p, weights_only=False)["model"] for p in (ck / "epoch_001.pt", ck / "epoch_002.pt", avg))
    key = "heads.loc_out.weight"
    assert torch.allclose(m[key], (a[key] + b[key]) / 2)
    assert main(["average", str(ck / "epoch_001.pt"), "--out", str(avg)]) == 2  # one is not an average

    (tmp_path / "val" / "s" / "img").mkdir(parents=True)
    for k in range(8):
        frame = np.full((120, 160, 3), 100, np.uint8)
        frame[40:70, 50 + 2 * k:80 + 2 * k] = 250
        cv2.imwrite(str(tmp_path / "val" / "s" / "img" / f"{k + 1:04d}.jpg"), frame)
    (tmp_path / "val" / "s" / "groundtruth_rect.txt").write_text("".join(f"{50 + 2 * k},40,30,30\n" for k in range(8)))
    out = tmp_path / "rank.json"
    assert main(["rank", str(avg), str(ck / "epoch_002.pt"), "--dataset", str(tmp_path / "val"), "--starts", "3",
                 "--precision", "fp32", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 2 and rows[0]["success_auc"] >= rows[1]["success_auc"]
    assert main(["rank", str(avg), "--dataset", str(tmp_path / "val"), "--starts", "0"]) == 2
    from tracker.eval.datasets import load_dataset
    from tracker.inference import _load_model

    seq = load_dataset(tmp_path / "val")[0]
    net = _load_model(avg, torch.device("cpu"))
    assert 0.0 <= multi_start_auc(net, seq, 3, "fp32") <= 1.0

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

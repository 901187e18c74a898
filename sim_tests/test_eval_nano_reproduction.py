"""The OPE toolkit against an independent measurement: cv2.TrackerNano on the three shared sequences.

Measured elsewhere (init on frame 1's box, pysot formulas): precision / success AUC
boat1 1.000 / 0.888, person12_1 0.871 / 0.736, MountainBike6 1.000 / 0.718. The toolkit must agree within 0.01.
"""

from __future__ import annotations

import json

import pytest

from tracker.eval.cli import main

EXPECTED = {
    "uav123_10fps_boat1": (1.000, 0.888),
    "uav123_10fps_person12_1": (0.871, 0.736),
    "dtb70_MountainBike6": (1.000, 0.718),
}


@pytest.mark.shared
@pytest.mark.slow
def test_eval_cli_reproduces_independent_nano_measurement(shared, tmp_path, capsys):
    data = shared("data/sequences")
    model = shared("models/nanotrack_v2")
    out = tmp_path / "eval"
    summary_path = tmp_path / "summary.json"
    rc = main(
        [
            "--dataset",
            str(data),
            "--tracker",
            "nano",
            "--nano-model",
            str(model),
            "--workers",
            "2",
            "--out",
            str(out),
            "--json",
            str(summary_path),
            "--no-progress",
        ]
    )
    assert rc == 0
    summary = json.loads(summary_path.read_text())
    nano = summary["trackers"]["NanoTrack"]
    for seq, (precision, auc) in EXPECTED.items():
        got = nano["sequences"][seq]
        assert got["precision"] == pytest.approx(precision, abs=0.01), seq
        assert got["success_auc"] == pytest.approx(auc, abs=0.01), seq
        lines = (out / "results" / data.name / "NanoTrack" / f"{seq}.txt").read_text().splitlines()
        assert len(lines) == got["frames"] and len(lines[1].split(",")) == 4
    assert nano["fps"] > 0 and set(nano) >= {"precision", "norm_precision", "success_auc", "fps", "sequences"}
    assert nano["attributes"]["MB"]["n_sequences"] == 1  # from MountainBike6's attribute file
    for name in ("success_plot.png", "precision_plot.png", "norm_precision_plot.png"):
        assert (out / name).stat().st_size > 5000
    assert "NanoTrack" in capsys.readouterr().out

"""`followme bench tracker` on a small fake sequence folder: JSON shape and skip reporting."""

from __future__ import annotations

import json

import cv2
import numpy as np

from tracker.bench_tracker import main


def _dataset(root, n=6):
    img = root / "seq" / "img"
    img.mkdir(parents=True)
    for k in range(n):
        frame = np.random.default_rng(0).integers(90, 110, (120, 160, 3), dtype=np.uint8)
        frame[40:70, 30 + 2 * k : 60 + 2 * k] = 255
        cv2.imwrite(str(img / f"{k + 1:04d}.jpg"), frame)
    (root / "seq" / "groundtruth_rect.txt").write_text("".join(f"{30 + 2 * k},40,30,30\n" for k in range(n)))
    return root


def test_bench_reports_median_and_skips_unavailable(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FOLLOWME_NANO_MODEL", str(tmp_path / "no_model"))  # a folder without the ONNX pair
    data = _dataset(tmp_path / "data")
    out = tmp_path / "bench.json"
    rc = main(
        [
            "--dataset",
            str(data),
            "--frames",
            "3",
            "--warmup",
            "1",
            "--tracker",
            "mil",
            "--tracker",
            "nano",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    result = json.loads(out.read_text())
    mil = result["trackers"]["mil"]
    assert mil["frames"] == 3 and mil["median_ms"] > 0 and mil["p90_ms"] >= mil["median_ms"]
    assert "nanotrack_backbone_sim.onnx" in result["trackers"]["nano"]["skipped"]
    assert "skipped" in capsys.readouterr().out


def test_bench_times_the_shipped_nanotrack_without_a_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("FOLLOWME_NANO_MODEL", raising=False)
    out = tmp_path / "bench.json"
    rc = main(["--dataset", str(_dataset(tmp_path / "data")), "--frames", "3", "--warmup", "1", "--tracker", "nano",
               "--json", str(out)])
    assert rc == 0
    nano = json.loads(out.read_text())["trackers"]["nano"]
    assert nano["frames"] == 3 and nano["median_ms"] > 0


def test_bench_rejects_bad_arguments(tmp_path):
    assert main(["--dataset", str(tmp_path), "--frames", "0"]) == 2

"""`followme bench gcs`: a short run through the console script's dispatcher prints every figure."""
from __future__ import annotations

import json

from app.cli import main


def test_bench_gcs_runs_and_reports_every_figure(capsys, monkeypatch) -> None:
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")  # the CLI would otherwise set it for this whole process
    assert main(["bench", "gcs", "--json", "--rounds", "3", "--status-s", "0.5"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert 0 < result["track_rectangle_ack_ms_median"] <= result["track_rectangle_ack_ms_p95"] < 2000
    assert result["tracking_status_hz"] > 0  # 20 Hz configured; a loaded machine may fall short
    assert result["garbage_datagrams_per_s"] > 0
    assert result["mjpeg_encode_ms_median"] > 0 and result["mjpeg_frame_kib"] > 0
    assert "640x360" in result["frame"]
    # as threads and through the ground-station process: the selection and the web Abort reached the stand-in
    for mode in ("threads", "process"):
        assert 0 < result[f"{mode}_track_rectangle_ack_ms_median"] <= result[f"{mode}_track_rectangle_ack_ms_p95"]
        assert 0 < result[f"{mode}_web_abort_ms_median"] <= result[f"{mode}_web_abort_ms_p95"] < 2000

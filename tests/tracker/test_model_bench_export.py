"""`followme bench model` and `followme export --onnx` on the tiny variant (fast; no timing assertions)."""
from __future__ import annotations

import json

import pytest
import torch

from tracker import bench, export
from tracker.model import build_sgdvit


def test_bench_reports_the_documented_keys(capsys):
    report = bench.run_model_bench("tiny", runs=3, warmup=1, with_onnx=False, matmul_n=128)
    for key in ("fp32_ms", "bf16_ms", "gflop_per_frame", "bf16_floor_ms", "fp32_p90_ms", "peak_fp32_gflops"):
        assert key in report
    assert report["fp32_ms"] > 0 and report["gflop_per_frame"] > 0
    if report["bf16_supported"]:
        assert report["bf16_ms"] > 0 and report["bf16_floor_ms"] > 0
    assert bench.model_main(["--json", "--variant", "tiny", "--runs", "2", "--warmup", "0", "--no-onnx",
                            "--matmul-size", "128"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["variant"] == "tiny" and printed["runs"] == 2


def test_reference_flop_count_matches_the_facts():
    model = build_sgdvit("reference").eval()
    z = torch.rand(1, 3, 127, 127) * 255
    x = torch.rand(1, 3, 287, 287) * 255
    with torch.inference_mode():
        tf = model.template_features(z)
    gflop = bench.count_gflop(model, tf, x)
    # facts: about 10.7 GMAC for the search path -> about 21.4 GFLOP
    assert 19.0 < gflop < 23.0


def test_export_writes_onnx_that_matches_torch(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    out = tmp_path / "frame.onnx"
    assert export.main(["--onnx", str(out), "--variant", "tiny"]) == 0
    assert out.is_file() and export.template_path(out).is_file()
    torch.manual_seed(0)
    model = build_sgdvit("tiny").eval()
    export.export_per_frame(model, out)
    export.export_template(model, export.template_path(out))
    z = torch.rand(1, 3, 127, 127) * 255
    x = torch.rand(1, 3, 287, 287) * 255
    with torch.inference_mode():
        tf = model.template_features(z)
        ref = model.track_features(tf, x)
    template_session = ort.InferenceSession(str(export.template_path(out)), providers=["CPUExecutionProvider"])
    kernel, key, value = template_session.run(None, {"z": z.numpy()})
    frame_session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    loc, cls1, cls2 = frame_session.run(None, {"x": x.numpy(), "template_kernel": kernel, "template_key": key,
                                               "template_value": value})
    for name, got in (("loc", loc), ("cls1", cls1), ("cls2", cls2)):
        assert abs(torch.from_numpy(got) - ref[name]).max() < 1e-3, name


def test_followme_cli_dispatches_bench_model(capsys):
    from app.cli import main

    assert main(["bench", "model", "--json", "--variant", "tiny", "--runs", "1", "--warmup", "0", "--no-onnx",
                 "--matmul-size", "64", "--no-twin"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["inference_twin"] is False and report["gflop_per_frame"] > 0

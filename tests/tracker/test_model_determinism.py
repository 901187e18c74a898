"""Eval-mode SGDViT is deterministic: bit-identical outputs in two runs and in two processes (CPU) with the same
number of torch threads (the traced per-frame graph's plain convs pick their oneDNN blocking by thread count; the
eager twin's pre-packed convs do not, so it is bit-identical across thread counts too)."""
from __future__ import annotations

import subprocess
import sys

import torch

from tracker import checkpoint
from tracker.model import build_sgdvit

SCRIPT = """
import sys, torch
from tracker import checkpoint
torch.set_num_threads(int(sys.argv[3]))
model = checkpoint.load(sys.argv[1])
model.use_traced_graph = sys.argv[4] == "graph"
g = torch.Generator().manual_seed(7)
z = torch.rand(1, 3, 127, 127, generator=g) * 255
x = torch.rand(1, 3, 287, 287, generator=g) * 255
with torch.inference_mode():
    out = model.track_features(model.template_features(z), x)
torch.save({k: v.clone() for k, v in out.items()}, sys.argv[2])
"""


def _inputs():
    g = torch.Generator().manual_seed(7)
    return torch.rand(1, 3, 127, 127, generator=g) * 255, torch.rand(1, 3, 287, 287, generator=g) * 255


def test_two_runs_and_two_processes_are_bit_identical(tmp_path):
    torch.manual_seed(11)
    model = build_sgdvit("tiny")
    path = checkpoint.save(model, tmp_path / "tiny.safetensors")
    model = checkpoint.load(path)
    z, x = _inputs()
    with torch.inference_mode():
        tf = model.template_features(z)
        first = model.track_features(tf, x)
        second = model.track_features(tf, x)
    for key in ("loc", "cls1", "cls2"):
        assert torch.equal(first[key], second[key])
    with torch.inference_mode():
        model.use_traced_graph = False
        eager = model.track_features(tf, x)
    threads = torch.get_num_threads()
    runs = {"same threads, graph": (threads, "graph", first),
            "other threads, eager twin": (1 if threads > 1 else 2, "eager", eager)}
    for label, (n, path_kind, expected) in runs.items():
        out_file = tmp_path / f"out-{path_kind}.pt"
        subprocess.run([sys.executable, "-c", SCRIPT, str(path), str(out_file), str(n), path_kind], check=True,
                       timeout=120)
        other = torch.load(out_file)
        for key in ("loc", "cls1", "cls2"):
            assert torch.equal(expected[key], other[key]), (label, key)


def test_bf16_autocast_runs_are_bit_identical():
    from tracker.model import bf16_supported

    if not bf16_supported():
        import pytest

        pytest.skip("CPU has no native bf16")
    torch.manual_seed(12)
    model = build_sgdvit("tiny").eval()
    z, x = _inputs()
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        tf = model.template_features(z)
        first = model.track_features(tf, x)
        second = model.track_features(tf, x)
    for key in ("loc", "cls1", "cls2"):
        assert torch.equal(first[key], second[key])

"""`followme bench model`: speed of the per-frame SGDViT path on this machine, its FLOPs and compute floor.

Reports median / p90 ms of `track_features` (template cached) in fp32 and bf16 autocast, the counted GFLOP per
frame, the measured peak fp32 / bf16 matmul rate, the resulting floor, and ONNX Runtime speed when installed.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from tracker import checkpoint as ckpt
from tracker.export import export_per_frame, per_frame_inputs
from tracker.model import bf16_supported, build_sgdvit
from tracker.model.config import VARIANTS

log = logging.getLogger(__name__)


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))
    return ordered[index]


def time_ms(fn: Callable[[], Any], runs: int, warmup: int) -> list[float]:
    """Wall-clock ms of `fn()` over `runs` calls after `warmup` calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        out.append((time.perf_counter() - start) * 1000.0)
    return out


def summarize(samples: list[float]) -> dict[str, float]:
    return {"median": statistics.median(samples), "p90": _percentile(samples, 0.9), "min": min(samples)}


def count_gflop(model: torch.nn.Module, template: Any, x: torch.Tensor) -> float:
    """GFLOP of one track_features call, counted by torch's FlopCounterMode (matmul/conv/attention ops)."""
    from torch.utils.flop_counter import FlopCounterMode

    was = getattr(model, "use_inference_twin", None)
    if was is not None:
        model.use_inference_twin = False  # count the model's own graph (folded BatchNorm adds none)
    try:
        with torch.inference_mode(), FlopCounterMode(display=False) as counter:
            model.track_features(template, x)
    finally:
        if was is not None:
            model.use_inference_twin = was
    return counter.get_total_flops() / 1e9


def peak_matmul_gflops(dtype: torch.dtype, n: int = 2048, runs: int = 25) -> float:
    """Best measured GFLOP/s of an n x n x n matmul in `dtype` (the machine's practical peak)."""
    a = torch.randn(n, n).to(dtype)
    b = torch.randn(n, n).to(dtype)
    with torch.inference_mode():
        samples = time_ms(lambda: torch.mm(a, b), runs=runs, warmup=2)
    return 2.0 * n ** 3 / (min(samples) / 1000.0) / 1e9


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def onnx_runtime_check(model: torch.nn.Module, template: Any, x: torch.Tensor, reference: dict[str, torch.Tensor],
                       runs: int, warmup: int) -> dict[str, Any]:
    """Export the per-frame path, run it in ONNX Runtime (CPU), return ms and max abs diff vs torch fp32."""
    try:
        import onnxruntime as ort
    except ImportError:
        return {"ort_available": False}

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sgdvit_frame.onnx"
        export_per_frame(model, path)
        options = ort.SessionOptions()
        options.intra_op_num_threads = torch.get_num_threads()
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        feeds = {k: v.numpy() for k, v in per_frame_inputs(template, x).items()}
        outputs = [o.name for o in session.get_outputs()]
        result = dict(zip(outputs, session.run(outputs, feeds)))
        samples = time_ms(lambda: session.run(outputs, feeds), runs=runs, warmup=warmup)
    diff = max(float((torch.from_numpy(result[k]) - reference[k]).abs().max()) for k in ("loc", "cls1", "cls2"))
    stats = summarize(samples)
    return {"ort_available": True, "ort_ms": stats["median"], "ort_p90_ms": stats["p90"],
            "ort_max_abs_diff": diff, "ort_version": ort.__version__}


def run_model_bench(variant: str = "reference", checkpoint: str | None = None, runs: int = 30, warmup: int = 5,
                    threads: int | None = None, with_onnx: bool = True, seed: int = 0,
                    matmul_n: int = 2048, use_twin: bool = True) -> dict[str, Any]:
    """Measure everything `followme bench model` reports; returns one flat dict."""
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    if checkpoint:
        model = ckpt.load_official(checkpoint) if checkpoint.endswith((".pth", ".pt")) else ckpt.load(checkpoint)
    else:
        model = build_sgdvit(variant)
    model.eval()
    model.use_inference_twin = use_twin
    g = torch.Generator().manual_seed(seed)
    z = torch.rand(1, 3, 127, 127, generator=g) * 255
    x = torch.rand(1, 3, 287, 287, generator=g) * 255
    with torch.inference_mode():
        template = model.template_features(z)
        reference = model.track_features(template, x)

    def fp32_call() -> None:
        with torch.inference_mode():
            model.track_features(template, x)

    def bf16_call() -> None:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            model.track_features(template, x)

    log.info("timing fp32 (%d runs)", runs)
    fp32 = summarize(time_ms(fp32_call, runs, warmup))
    has_bf16 = bf16_supported()
    bf16 = None
    if has_bf16:
        log.info("timing bf16 autocast (%d runs)", runs)
        bf16 = summarize(time_ms(bf16_call, runs, warmup))
    gflop = count_gflop(model, template, x)
    log.info("measuring peak matmul rates")
    peak_fp32 = peak_matmul_gflops(torch.float32, matmul_n)
    peak_bf16 = peak_matmul_gflops(torch.bfloat16, matmul_n) if has_bf16 else None
    report: dict[str, Any] = {
        "variant": model.config.variant,
        "inference_twin": use_twin,
        "cpu": _cpu_name(),
        "threads": torch.get_num_threads(),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "torch": torch.__version__,
        "runs": runs,
        "fp32_ms": fp32["median"],
        "fp32_p90_ms": fp32["p90"],
        "fp32_min_ms": fp32["min"],
        "bf16_supported": has_bf16,
        "bf16_ms": bf16["median"] if bf16 else None,
        "bf16_p90_ms": bf16["p90"] if bf16 else None,
        "bf16_min_ms": bf16["min"] if bf16 else None,
        "gflop_per_frame": gflop,
        "peak_fp32_gflops": peak_fp32,
        "peak_bf16_gflops": peak_bf16,
        "fp32_floor_ms": gflop / peak_fp32 * 1000.0,
        "bf16_floor_ms": gflop / peak_bf16 * 1000.0 if peak_bf16 else None,
    }
    if bf16 and peak_bf16:
        report["bf16_x_floor"] = bf16["median"] / report["bf16_floor_ms"]
    if with_onnx:
        log.info("exporting to ONNX and timing ONNX Runtime")
        report.update(onnx_runtime_check(model, template, x, reference, runs, warmup))
    return report


def _format(report: dict[str, Any]) -> str:
    def f(v: Any, spec: str = ".1f") -> str:
        return "n/a" if v is None else format(v, spec)

    lines = [
        (f"SGDViT per-frame path ({report['variant']}) on {report['cpu']}, {report['threads']} threads, "
        f"load avg {f(report['load_average_1min'], '.2f')}, torch {report['torch']}, {report['runs']} runs, "
        f"inference twin {'on' if report['inference_twin'] else 'off'}"),
        (f"  fp32 : median {f(report['fp32_ms'])} ms   p90 {f(report['fp32_p90_ms'])} ms   "
        f"min {f(report['fp32_min_ms'])} ms"),
        (f"  bf16 : median {f(report['bf16_ms'])} ms   p90 {f(report['bf16_p90_ms'])} ms   "
        f"min {f(report['bf16_min_ms'])} ms   (autocast; native bf16: {report['bf16_supported']})"),
        f"  work : {report['gflop_per_frame']:.2f} GFLOP per frame (counted)",
        (f"  peak : fp32 {f(report['peak_fp32_gflops'], '.0f')} GFLOP/s, bf16 {f(report['peak_bf16_gflops'], '.0f')} "
        f"GFLOP/s (2048^3 matmul)"),
        f"  floor: fp32 {f(report['fp32_floor_ms'])} ms, bf16 {f(report['bf16_floor_ms'])} ms"
        + (f"  (bf16 median = {report['bf16_x_floor']:.1f}x floor)" if "bf16_x_floor" in report else ""),
    ]
    if report.get("ort_available"):
        lines.append(f"  ORT  : median {f(report['ort_ms'])} ms   p90 {f(report['ort_p90_ms'])} ms   "
                     f"max abs diff vs torch fp32 {report['ort_max_abs_diff']:.2e} (onnxruntime "
                     f"{report['ort_version']})")
    elif "ort_available" in report:
        lines.append("  ORT  : onnxruntime not installed (pip install followme[onnx])")
    return "\n".join(lines)


def model_main(argv: list[str]) -> int:
    """Entry point of `followme bench model [--json]`."""
    parser = argparse.ArgumentParser(prog="followme bench model", description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--variant", choices=VARIANTS, default="reference")
    parser.add_argument("--checkpoint", help="weights to time (project .safetensors or official .pth)")
    parser.add_argument("--runs", type=int, default=30, help="timed calls per precision (>= 30 recommended)")
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--no-onnx", action="store_true", help="skip the ONNX Runtime comparison")
    parser.add_argument("--no-twin", action="store_true",
                        help="time the plain eager graph (no BN folding / channels_last / merged convs)")
    parser.add_argument("--matmul-size", type=int, default=2048, help="side of the peak-rate matmul")
    args = parser.parse_args(argv)
    if args.runs < 1 or args.warmup < 0 or args.matmul_size < 16:
        parser.error(f"--runs must be >= 1, --warmup >= 0, --matmul-size >= 16; got {args.runs}, "
                     f"{args.warmup}, {args.matmul_size}")
    report = run_model_bench(args.variant, args.checkpoint, args.runs, args.warmup, args.threads,
                             with_onnx=not args.no_onnx, matmul_n=args.matmul_size,
                             use_twin=not args.no_twin)
    print(json.dumps(report, sort_keys=True) if args.json else _format(report))
    return 0

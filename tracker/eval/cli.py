"""`followme eval`: one-pass evaluation of SGDViT / Nano / MIL on a dataset folder.

Writes per-sequence result files (pysot layout), a JSON summary, and success / precision plots under --out.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from tracker.bench_tracker import passive_omp_wait
from tracker.config import SGDViTTrackerConfig
from tracker.eval.datasets import FORMATS, DatasetError, load_dataset
from tracker.eval.plots import plot_all
from tracker.eval.runner import TrackerSpec, evaluate, summary_dict, write_boxes
from tracker.types import TrackerError

logger = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="followme eval", description=__doc__.splitlines()[0])
    p.add_argument("--dataset", required=True, type=Path, help="dataset folder")
    p.add_argument("--format", default="auto", choices=FORMATS, help="dataset layout (default: auto-detect)")
    p.add_argument(
        "--tracker",
        action="append",
        choices=("sgdvit", "nano", "mil"),
        help="tracker to evaluate (repeatable)",
    )
    p.add_argument(
        "--checkpoint", type=Path, help="SGDViT weights (default: tracker/weights/sgdvit_default.safetensors)"
    )
    p.add_argument("--precision", default="bf16", choices=("bf16", "fp32"), help="SGDViT compute precision")
    p.add_argument("--device", default="cpu", help="SGDViT torch device (default cpu)")
    p.add_argument(
        "--sgdvit-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="SGDViT tracker hyper-parameter, e.g. window_influence=0.42 (repeatable)",
    )
    p.add_argument("--sgdvit-gumbel-seed", type=int, default=None, metavar="N",
                   help="sample the saliency mask's Gumbel noise at inference, seeded, as the authors' code does "
                        "(how the paper's figures were made); default: the noise-free argmax")
    p.add_argument("--nano-model", type=Path, help="NanoTrack ONNX folder (default: $FOLLOWME_NANO_MODEL)")
    p.add_argument("--sequence", action="append", help="evaluate only these sequences (repeatable)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--out", type=Path, default=Path("runs/eval"), help="output folder (default runs/eval)")
    p.add_argument("--json", type=Path, help="also write the JSON summary here")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def parse_params(items: list[str]) -> dict[str, int | float]:
    """`KEY=VALUE` strings -> {key: int (written as one, e.g. 2) or float}; the tracker config then checks names,
    ranges and which keys take integers."""
    out: dict[str, int | float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--sgdvit-param expects KEY=VALUE; got {item!r}")
        try:
            out[key.strip()] = int(value) if value.strip().lstrip("+-").isdigit() else float(value)
        except ValueError:
            raise ValueError(f"--sgdvit-param {key}: {value!r} is not a number") from None
    return out


def specs_from_args(args: argparse.Namespace) -> list[TrackerSpec]:
    names = args.tracker or ["sgdvit"]
    specs = []
    for name in dict.fromkeys(names):  # keep order, drop repeats
        if name == "sgdvit":
            kw: dict = {"device": args.device, "precision": args.precision, **parse_params(args.sgdvit_param)}
            if args.checkpoint is not None:
                kw["checkpoint"] = str(args.checkpoint)
            if args.sgdvit_gumbel_seed is not None:
                kw["gumbel_seed"] = args.sgdvit_gumbel_seed
            specs.append(TrackerSpec("sgdvit", kw, "SGDViT"))
        elif name == "nano":
            kw = {"model_dir": str(args.nano_model)} if args.nano_model else {}
            specs.append(TrackerSpec("nano", kw, "NanoTrack"))
        else:
            specs.append(TrackerSpec("mil", {}, "MIL"))
    return specs


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)

    passive_omp_wait()  # before torch loads; worker processes inherit it
    if args.workers < 1:
        print(f"followme eval: --workers must be >= 1 (got {args.workers})", file=sys.stderr)
        return 2
    try:
        sequences = load_dataset(args.dataset, args.format)
        if args.sequence:
            wanted = set(args.sequence)
            missing = wanted - {s.name for s in sequences}
            if missing:
                raise DatasetError(f"{args.dataset}: no sequence named {', '.join(sorted(missing))}")
            sequences = [s for s in sequences if s.name in wanted]
        specs = specs_from_args(args)
        reports = evaluate(specs, sequences, workers=args.workers, progress=not args.no_progress)
    except (DatasetError, TrackerError, ValueError) as exc:
        print(f"followme eval: {exc}", file=sys.stderr)
        return 1
    dataset_name = args.dataset.resolve().name
    out: Path = args.out
    for label, rep in reports.items():
        for name, run in rep.runs.items():
            write_boxes(out / "results" / dataset_name / label / f"{name}.txt", run.boxes)
            write_boxes_scores = out / "scores" / dataset_name / label / f"{name}.txt"
            write_boxes_scores.parent.mkdir(parents=True, exist_ok=True)
            write_boxes_scores.write_text("\n".join(f"{s:.6f}" for s in run.scores) + "\n")
    summary = summary_dict(reports, dataset_name)
    summary["config"] = {
        "dataset": str(args.dataset),
        "format": args.format,
        "trackers": [{"name": s.name, "label": s.display, "kwargs": s.kwargs} for s in specs],
        "sgdvit_hyperparameters": _resolved_sgdvit(specs),
        "workers": args.workers,
    }
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(summary, indent=2)
    (out / "summary.json").write_text(text + "\n")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    plots = plot_all({k: r.overall for k, r in reports.items()}, out, dataset_name)
    attrs = sorted({a for r in reports.values() for a in r.by_attribute})
    for a in attrs:
        plots += plot_all(
            {k: r.by_attribute[a] for k, r in reports.items() if a in r.by_attribute},
            out / "attributes",
            dataset_name,
            a,
        )
    print(format_table(summary))
    print(f"\nresults, summary.json and {len(plots)} plots in {out}")
    return 0


def _resolved_sgdvit(specs: list[TrackerSpec]) -> dict | None:
    for spec in specs:
        if spec.name == "sgdvit":
            known = SGDViTTrackerConfig().to_dict().keys()
            return SGDViTTrackerConfig.from_kwargs(
                **{k: v for k, v in spec.kwargs.items() if k in known}
            ).to_dict()
    return None


def format_table(summary: dict) -> str:
    """Plain-text OPE table: one row per tracker and per (tracker, sequence)."""
    lines = [f"{'tracker':<12} {'sequence':<28} {'prec@20':>8} {'normP@.2':>8} {'succAUC':>8} {'fps':>8}"]
    for label, t in summary["trackers"].items():
        for seq, s in t["sequences"].items():
            lines.append(
                f"{label:<12} {seq:<28} {s['precision']:>8.3f} {s['norm_precision']:>8.3f} "
                f"{s['success_auc']:>8.3f} {s['fps']:>8.1f}"
            )
        lines.append(
            f"{label:<12} {'ALL':<28} {t['precision']:>8.3f} {t['norm_precision']:>8.3f} "
            f"{t['success_auc']:>8.3f} {t['fps']:>8.1f}"
        )
    return "\n".join(lines)

"""Training-side tools: export a training checkpoint as shipped fp16 weights; OPE on seeded synthetic clips.

`python -m tracker.train.tools export RUN/checkpoints/best.pt tracker/weights/sgdvit_default.safetensors`
`python -m tracker.train.tools synthetic-eval --checkpoint W --sequences 10 --frames 100 [--tracker mil]`
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

from tracker.baselines import make_tracker
from tracker.checkpoint import save
from tracker.config import SGDViTTrackerConfig
from tracker.eval.cli import parse_params
from tracker.eval.datasets import load_dataset, select_named
from tracker.eval.metrics import score_sequence
from tracker.inference import SGDViTTracker, _load_model
from tracker.model import build_sgdvit
from tracker.synthetic import synthetic_sequence
from tracker.train.trainer import CHECKPOINT_FORMAT
from tracker.train.validate import track_frames
from tracker.types import TrackerError

log = logging.getLogger(__name__)

SYNTHETIC_EVAL_SEED0 = 0  # the benchmark's clips: seeds 0..n-1 (validation during training uses 900000+)


def model_from_training_checkpoint(path: Path) -> tuple[torch.nn.Module, dict]:
    """Rebuild the SGDViT model stored in a `followme train` checkpoint; returns (model, checkpoint blob)."""
    if not Path(path).is_file():
        raise TrackerError(f"checkpoint not found: {path}")
    blob = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        raise TrackerError(f"{path} is not a `followme train` checkpoint")
    model = build_sgdvit(blob.get("variant") or blob["config"]["variant"])
    model.load_state_dict(blob["model"])
    return model.eval(), blob


def export_weights(checkpoint: Path, out: Path, extra_meta: dict | None = None) -> Path:
    """Training checkpoint -> fp16 safetensors with the run's provenance in the metadata."""
    model, blob = model_from_training_checkpoint(checkpoint)
    state = blob["state"]
    meta = {"source_checkpoint": str(checkpoint), "epoch": state["epoch"], "global_step": state["global_step"],
            "pairs_seen": state["pairs_seen"], "wall_s": round(state["wall_s"], 1),
            "skipped_steps": state["skipped_steps"], "train_config": blob["config"], **(extra_meta or {})}
    path = save(model, out, extra_meta=meta, dtype=torch.float16)
    size_mb = path.stat().st_size / 1e6
    if size_mb > 50:
        raise TrackerError(f"{path} is {size_mb:.1f} MB; shipped weights must be <= 50 MB")
    log.info("exported %s -> %s (%.1f MB, fp16)", checkpoint, path, size_mb)
    return path


def synthetic_eval(make_tracker, n_sequences: int, n_frames: int, first_seed: int = SYNTHETIC_EVAL_SEED0) -> dict:
    """Success AUC / precision@20 of a tracker factory over seeded synthetic clips (seeds first_seed + 0..n-1)."""
    rows = []
    t0 = time.perf_counter()
    for k in range(n_sequences):
        frames, gt = synthetic_sequence(first_seed + k, n_frames)
        t1 = time.perf_counter()
        pred = track_frames(make_tracker(), frames, gt[0])
        s = score_sequence(gt, pred)
        rows.append({"seed": first_seed + k, "success_auc": s.success_auc,
                     "precision_20px": s.precision_20px, "fps": n_frames / (time.perf_counter() - t1)})
        log.info("synthetic seed %d: AUC %.3f, P@20 %.3f", k, s.success_auc, s.precision_20px)
    return {"sequences": rows, "success_auc": float(np.mean([r["success_auc"] for r in rows])),
            "precision_20px": float(np.mean([r["precision_20px"] for r in rows])),
            "n_frames": n_frames, "seconds": time.perf_counter() - t0}


def parse_grid(items: list[str]) -> dict[str, list[float]]:
    """["window_influence=0.3,0.45", "lr=0.3"] -> {"window_influence": [0.3, 0.45], "lr": [0.3]}."""
    known = set(SGDViTTrackerConfig().to_dict())
    grid: dict[str, list[float]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or key not in known:
            raise TrackerError(f"--grid {item!r}: expected KEY=V1,V2,... with KEY one of {sorted(known)}")
        try:
            grid[key] = [float(v) for v in values.split(",") if v.strip()]
        except ValueError as exc:
            raise TrackerError(f"--grid {item!r}: values must be numbers ({exc})") from exc
        if not grid[key]:
            raise TrackerError(f"--grid {item!r}: no values")
    return grid


def average_checkpoints(paths: list[Path], out: Path) -> Path:
    """Uniform weight average of training checkpoints of one run (floating tensors averaged, BatchNorm counters
    from the last); written as a training checkpoint of the last one's state, so `export` and `rank` take it."""
    if len(paths) < 2:
        raise TrackerError(f"average: needs at least 2 checkpoints; got {len(paths)}")
    blobs = [model_from_training_checkpoint(Path(p))[1] for p in paths]
    keys = set(blobs[0]["model"])
    for p, b in zip(paths, blobs):
        if set(b["model"]) != keys or b.get("variant") != blobs[0].get("variant"):
            raise TrackerError(f"average: {p} is not the same model as {paths[0]}")
    merged = dict(blobs[-1])
    merged["model"] = {k: (torch.stack([b["model"][k].float() for b in blobs]).mean(0).to(blobs[-1]["model"][k].dtype)
                           if blobs[-1]["model"][k].is_floating_point() else blobs[-1]["model"][k])
                       for k in blobs[-1]["model"]}
    merged["averaged_from"] = [str(p) for p in paths]
    torch.save(merged, out)
    return out


def multi_start_auc(net: torch.nn.Module, seq, starts: int, precision: str = "bf16", **hp: float) -> float:
    """Mean success AUC of OPE runs started at `starts` evenly spaced frames of `seq` (each initialised on that
    frame's ground truth and run to the end; the last start keeps at least a quarter of the sequence). One
    drift decides a single OPE run, so on short validation sequences this is a much steadier estimate."""
    n = len(seq.frames)
    span = 0.75 * (n - 2) / max(starts - 1, 1)
    firsts = sorted({round(k * span) for k in range(starts)}) if starts > 1 else [0]
    aucs = []
    for first in firsts:
        gt = seq.gt[first:]
        if not np.all(np.isfinite(gt[0])) or gt[0][2] <= 0 or gt[0][3] <= 0:
            continue
        trk = SGDViTTracker(model=net, precision=precision, **hp)
        aucs.append(score_sequence(gt, track_frames(trk, list(seq.frames[first:]), gt[0])).success_auc)
    return float(np.mean(aucs)) if aucs else float("nan")


def tune_postprocess(net: torch.nn.Module, sequences: list, grid: dict[str, list[float]],
                     precision: str = "bf16", starts: int = 1) -> list[dict]:
    """Success AUC (mean over `sequences`, `starts` runs each) of every combination in `grid`, best first. For
    validation data only: the tracking-step hyper-parameters are chosen here, never on the evaluation sequences."""
    import itertools

    keys = sorted(grid)
    rows = []
    for values in itertools.product(*(grid[k] for k in keys)):
        hp = dict(zip(keys, values))
        aucs = [multi_start_auc(net, seq, starts, precision, **hp) for seq in sequences]
        rows.append({**hp, "success_auc": float(np.mean(aucs)), "per_sequence": [round(a, 4) for a in aucs]})
        log.info("%s: mean AUC %.4f", hp, rows[-1]["success_auc"])
    return sorted(rows, key=lambda r: -r["success_auc"])


def rank_checkpoints(paths: list[Path], sequences: list, starts: int, precision: str = "bf16",
                     **hp: float) -> list[dict]:
    """Validation AUC (multi-start, mean over `sequences`) of each training checkpoint, best first."""
    rows = []
    for path in paths:
        net = _load_model(path, torch.device("cpu"))
        aucs = [multi_start_auc(net, seq, starts, precision, **hp) for seq in sequences]
        rows.append({"checkpoint": str(path), "success_auc": float(np.mean(aucs)),
                     "per_sequence": [round(a, 4) for a in aucs]})
        log.info("%s: mean AUC %.4f", path, rows[-1]["success_auc"])
    return sorted(rows, key=lambda r: -r["success_auc"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tracker.train.tools")
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="training checkpoint -> fp16 safetensors")
    e.add_argument("checkpoint")
    e.add_argument("out")
    e.add_argument("--tracking", action="append", default=[], metavar="KEY=VALUE",
                   help="tracking-step hyper-parameter stored with the weights as their default, e.g. "
                        "window_influence=0.4 (chosen with `tune` on validation data; repeatable)")
    s = sub.add_parser("synthetic-eval", help="OPE on seeded synthetic sequences")
    s.add_argument("--tracker", default="sgdvit", choices=["sgdvit", "mil", "nano"])
    s.add_argument("--checkpoint", default=None, help="SGDViT weights: .safetensors or a training .pt")
    s.add_argument("--precision", default="bf16", choices=["bf16", "fp32"])
    s.add_argument("--sequences", type=int, default=10)
    s.add_argument("--frames", type=int, default=100)
    s.add_argument("--first-seed", type=int, default=SYNTHETIC_EVAL_SEED0,
                   help=f"seed of the first clip (default {SYNTHETIC_EVAL_SEED0}, the reported set; "
                        "tune hyper-parameters on another range)")
    s.add_argument("--sgdvit-param", action="append", default=[], metavar="KEY=VALUE",
                   help="SGDViT tracker hyper-parameter, e.g. window_influence=0.6 (repeatable)")
    s.add_argument("--json", default=None)
    t = sub.add_parser("tune", help="grid search of the tracking-step hyper-parameters on validation sequences")
    t.add_argument("--checkpoint", required=True, help="SGDViT weights: .safetensors or a training .pt")
    t.add_argument("--dataset", required=True, help="folder of validation sequences (never the evaluation set)")
    t.add_argument("--sequence", action="append", default=[], help="only these sequences (repeatable)")
    t.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...", required=True)
    t.add_argument("--precision", default="bf16", choices=["bf16", "fp32"])
    t.add_argument("--starts", type=int, default=1, help="OPE runs per sequence from evenly spaced frames")
    t.add_argument("--json", default=None)
    a = sub.add_parser("average", help="uniform weight average of training checkpoints (-> a training .pt)")
    a.add_argument("checkpoints", nargs="+")
    a.add_argument("--out", required=True)
    r = sub.add_parser("rank", help="rank training checkpoints by validation AUC (never the evaluation set)")
    r.add_argument("checkpoints", nargs="+", help="checkpoints (.pt or .safetensors)")
    r.add_argument("--dataset", required=True, help="folder of validation sequences")
    r.add_argument("--sequence", action="append", default=[], help="only these sequences (repeatable)")
    r.add_argument("--starts", type=int, default=4, help="OPE runs per sequence from evenly spaced frames")
    r.add_argument("--sgdvit-param", action="append", default=[], metavar="KEY=VALUE")
    r.add_argument("--precision", default="bf16", choices=["bf16", "fp32"])
    r.add_argument("--json", default=None)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        if args.cmd == "export":
            tracking = parse_params(args.tracking)
            SGDViTTrackerConfig.from_kwargs(**tracking)  # refuse unknown keys and out-of-range values now
            extra = {"tracking": tracking} if tracking else None
            print(export_weights(Path(args.checkpoint), Path(args.out), extra))
            return 0
        if args.cmd == "tune":
            return _tune_main(args)
        if args.cmd == "rank":
            return _rank_main(args)
        if args.cmd == "average":
            print(average_checkpoints([Path(p) for p in args.checkpoints], Path(args.out)))
            return 0
        if args.tracker == "sgdvit":
            hp = parse_params(args.sgdvit_param)
            if args.checkpoint and args.checkpoint.endswith(".pt"):
                net = model_from_training_checkpoint(Path(args.checkpoint))[0]
                factory = lambda: SGDViTTracker(model=net, precision=args.precision, **hp)
            else:
                factory = lambda: SGDViTTracker(checkpoint=args.checkpoint, precision=args.precision, **hp)
        else:
            factory = lambda: make_tracker(args.tracker)
        result = synthetic_eval(factory, args.sequences, args.frames, first_seed=args.first_seed)
    except (TrackerError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result["sgdvit_params"] = getattr(args, "sgdvit_param", [])
    print(f"{args.tracker}: synthetic success AUC {result['success_auc']:.3f}, P@20 {result['precision_20px']:.3f} "
          f"over {args.sequences} sequences x {args.frames} frames")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


def _validation_sequences(args: argparse.Namespace) -> list:
    if not 1 <= args.starts <= 50:
        raise TrackerError(f"--starts {args.starts}: allowed 1..50")
    sequences = list(load_dataset(Path(args.dataset)))
    if args.sequence:
        sequences = select_named(sequences, args.sequence, f"--sequence ({args.dataset})")
    return sequences


def _rank_main(args: argparse.Namespace) -> int:
    sequences = _validation_sequences(args)
    rows = rank_checkpoints([Path(p) for p in args.checkpoints], sequences, args.starts, args.precision,
                            **parse_params(args.sgdvit_param))
    print(f"{'mean AUC':>8}  checkpoint  per sequence ({', '.join(s.name for s in sequences)})")
    for r in rows:
        print(f"{r['success_auc']:>8.4f}  {r['checkpoint']}  {r['per_sequence']}")
    if args.json:
        Path(args.json).write_text(json.dumps({"sequences": [s.name for s in sequences], "rows": rows}, indent=2))
    return 0


def _tune_main(args: argparse.Namespace) -> int:
    grid = parse_grid(args.grid)
    sequences = _validation_sequences(args)
    net = _load_model(Path(args.checkpoint), torch.device("cpu"))
    rows = tune_postprocess(net, sequences, grid, args.precision, args.starts)
    keys = sorted(grid)
    print("  ".join(f"{k:>16}" for k in keys) + f"  {'mean AUC':>8}  per sequence ({', '.join(s.name for s in sequences)})")
    for r in rows:
        print("  ".join(f"{r[k]:>16g}" for k in keys) + f"  {r['success_auc']:>8.4f}  {r['per_sequence']}")
    if args.json:
        Path(args.json).write_text(json.dumps({"sequences": [s.name for s in sequences], "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

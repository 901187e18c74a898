"""`followme train --config F [--resume CKPT]` (also `python -m tracker.train` and under torchrun).

Prints a short report at the end: steps, skipped steps, corrupt images, wall time, pairs/s, best validation.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from tracker.types import TrackerError

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="followme train", description="Train SGDViT from a config/train/*.yaml file.")
    p.add_argument("--config", required=True, help="training config (YAML)")
    p.add_argument("--resume", default=None, help="training checkpoint (.pt) to continue exactly from")
    p.add_argument("--run-dir", default=None, help="override run_dir from the config")
    p.add_argument("--max-steps", type=int, default=None, help="override optim.max_steps")
    p.add_argument("--max-wall-s", type=float, default=None, help="override optim.max_wall_s (seconds)")
    p.add_argument("--export", default=None, metavar="OUT.safetensors",
                   help="when done, write the best checkpoint (else the last) as fp16 safetensors weights")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (logs only)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import dataclasses

    from tracker.train.config import load_config
    from tracker.train.trainer import Trainer

    try:
        cfg = load_config(args.config)
        if args.run_dir:
            cfg = dataclasses.replace(cfg, run_dir=args.run_dir)
        if args.max_steps is not None:
            cfg = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim, max_steps=args.max_steps))
        if args.max_wall_s is not None:
            if not 0 <= args.max_wall_s <= 1e7:
                raise TrackerError(f"--max-wall-s {args.max_wall_s}: allowed [0, 1e7] seconds")
            cfg = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim, max_wall_s=args.max_wall_s))
        trainer = Trainer(cfg, resume=args.resume, show_progress=not args.no_progress)
        summary = trainer.fit()
    except TrackerError as exc:
        print(f"followme train: error: {exc}", file=sys.stderr)
        return 2
    if trainer.is_main:
        print(f"run dir          {summary.run_dir}")
        print(f"optimizer steps  {summary.global_step} ({summary.skipped_steps} skipped: non-finite/huge loss)")
        print(f"pairs            {summary.pairs_seen} in {summary.wall_s:.0f} s = {summary.pairs_per_s:.2f} pairs/s")
        print(f"corrupt images   {summary.corrupt_images} skipped")
        if summary.best_epoch >= 0:
            print(f"best validation  {summary.best_score:.4f} at epoch {summary.best_epoch} -> {summary.best_checkpoint}")
        print(f"last checkpoint  {summary.last_checkpoint}")
        if args.export:
            from tracker.train.tools import export_weights

            source = summary.best_checkpoint or summary.last_checkpoint
            if source is None:
                print("followme train: error: --export: no checkpoint was written", file=sys.stderr)
                return 2
            try:
                out = export_weights(Path(source), Path(args.export),
                                     {"exported_from": str(source), "train_config": str(args.config)})
            except TrackerError as exc:
                print(f"followme train: error: --export: {exc}", file=sys.stderr)
                return 2
            print(f"exported         {source} -> {out}")
    return 0

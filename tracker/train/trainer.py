"""The SGDViT training loop: one code path for a single process and for torch.distributed (one process/device).

Seeded and resumable: a checkpoint holds model, optimizer, schedule position, sampler position and RNG states,
so `--resume` continues exactly. Rank 0 logs (progress bar, CSV, TensorBoard when installed, loss-curve PNG),
validates by OPE and writes checkpoints; every rank agrees on skipping a step whose loss is not finite.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from tracker.checkpoint import load
from tracker.eval.datasets import select_named
from tracker.model import bf16_supported, build_sgdvit
from tracker.model.mobile_backbone import load_nanotrack_backbone
from tracker.train.augmentation import AugmentParams
from tracker.train.config import TrainConfig, to_dict
from tracker.train.data import (
    DatasetError,
    PairConfig,
    PairDataset,
    SyntheticPairSource,
    TrackSource,
    read_corpus_tracks,
    read_crop511,
    read_got10k_raw,
    read_otb_folder,
)
from tracker.train.distill import Teacher, distill_loss
from tracker.train.init import init_geometric_attention, init_loc_head
from tracker.train.logs import CsvLog, plot_loss_curve
from tracker.train.losses import LossWeights, sgdvit_loss
from tracker.train.pseudo import read_pseudo_tracks
from tracker.train.schedule import ScheduleConfig, group_lr
from tracker.train.validate import validate
from tracker.types import TrackerError

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "followme-train-v1"


@dataclass
class TrainState:
    """Where the run is: what a checkpoint restores besides weights and optimizer."""

    epoch: int = 0  # current epoch (0-based)
    batch_in_epoch: int = 0  # next batch index within the epoch
    global_step: int = 0  # optimizer steps taken (skipped steps not counted)
    steps_seen: int = 0  # batches processed, skipped ones included
    skipped_steps: int = 0  # non-finite / too-large loss
    corrupt_images: int = 0
    pairs_seen: int = 0  # over all ranks
    wall_s: float = 0.0  # training time before this process started (resume)
    best_score: float = -1.0
    best_epoch: int = -1
    history: list[dict] = field(default_factory=list)  # per-epoch summaries


@dataclass(frozen=True)
class TrainSummary:
    """What `fit` returns (and the CLI prints)."""

    run_dir: Path
    global_step: int
    skipped_steps: int
    corrupt_images: int
    pairs_seen: int
    wall_s: float
    pairs_per_s: float
    best_score: float
    best_epoch: int
    last_checkpoint: Path | None
    best_checkpoint: Path | None


def dist_env() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from the torchrun environment (0, 1, 0 when absent)."""
    return (int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1")),
            int(os.environ.get("LOCAL_RANK", "0")))


def build_sources(cfg: TrainConfig) -> tuple[list, list[float]]:
    """Instantiate the configured datasets (DatasetError for missing / empty ones)."""
    sources, weights = [], []
    for d in cfg.data.datasets:
        name = d.name or d.kind
        if d.kind == "synthetic":
            src = SyntheticPairSource(n_scenes=d.n_scenes, min_box_px=max(cfg.data.min_box_px, 4.0))
            src.name = name
        else:
            if not Path(d.path).exists():
                raise DatasetError(f"dataset {name!r}: path not found: {d.path}")
            if d.kind == "otb":
                tracks = read_otb_folder(Path(d.path))
            elif d.kind == "corpus":
                tracks = read_corpus_tracks(Path(d.path), d.exclude)
            elif d.kind == "pseudo":
                tracks = read_pseudo_tracks(Path(d.path))
            elif d.kind == "got10k":
                tracks = read_got10k_raw(Path(d.path))
            else:
                tracks = read_crop511(Path(d.path), Path(d.anno))
            if d.exclude and d.kind not in ("corpus", "pseudo"):
                tracks = select_named(tracks, d.exclude, f"dataset {name!r} exclude ({d.path})", exclude=True,
                                      error=DatasetError)
            src = TrackSource(name, tracks, d.frame_range, cfg.data.min_box_px,
                              cache_bytes=cfg.data.image_cache_mb * 2**20)
        sources.append(src)
        weights.append(d.weight)
    return sources, weights


def _aug(a) -> AugmentParams:
    return AugmentParams(shift_px=a.shift_px, scale=a.scale, blur=a.blur, flip=a.flip, color=a.color, gray=0.0)


def _collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


class Trainer:
    """Train an SGDViT model from a TrainConfig; `fit()` runs to the end (or `optim.max_steps`)."""

    def __init__(self, cfg: TrainConfig, model: torch.nn.Module | None = None, sources: list | None = None,
                 weights: list[float] | None = None, resume: str | Path | None = None,
                 show_progress: bool | None = None) -> None:
        self.cfg = cfg
        self.rank, self.world, self.local_rank = dist_env()
        self.distributed = self.world > 1
        if self.distributed and not dist.is_initialized():
            backend = "nccl" if torch.cuda.is_available() else "gloo"
            dist.init_process_group(backend=backend)
        self.device = (torch.device("cuda", self.local_rank) if torch.cuda.is_available()
                       else torch.device("cpu"))
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
            # OpenCV's own pool on top of torch's threads oversubscribes small machines badly
            import cv2

            cv2.setNumThreads(1)
        torch.manual_seed(cfg.seed + self.rank)
        np.random.seed((cfg.seed + self.rank) % 2**32)
        self.run_dir = Path(cfg.run_dir)
        self.is_main = self.rank == 0
        if self.is_main:
            (self.run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
            (self.run_dir / "config.resolved.json").write_text(json.dumps(to_dict(cfg), indent=2))
        if model is None:
            model = build_sgdvit(cfg.variant)
            init_loc_head(model, cfg.loc_init_px)
            if cfg.geometric_attention_init:
                init_geometric_attention(model)
            if cfg.backbone_init:
                n = load_nanotrack_backbone(model, cfg.backbone_init)
                log.info("backbone: %d tensors from %s", n, cfg.backbone_init)
            if cfg.init:
                model.load_state_dict(load(cfg.init).state_dict())
                log.info("initialised from %s", cfg.init)
        self.model = model.to(self.device)
        self.teacher = Teacher(cfg.distill.teacher, self.device) if cfg.distill.teacher else None
        if self.teacher is not None:
            log.info("distillation: teacher %s (map weight %g, box weight %g)", cfg.distill.teacher,
                     cfg.distill.map_weight, cfg.distill.box_weight)
        if sources is None:
            sources, weights = build_sources(cfg)
        d = cfg.data
        self.dataset = PairDataset(sources, weights or [1.0] * len(sources), d.pairs_per_epoch, cfg.seed,
                                   PairConfig(neg_prob=d.neg_prob, gray_prob=d.gray_prob,
                                              negative_background=d.negative_labels == "background",
                                              threshold_quirk=d.label_threshold_quirk,
                                              template_aug=_aug(d.template_aug), search_aug=_aug(d.search_aug)))
        o = cfg.optim
        self.schedule = ScheduleConfig(epochs=o.epochs, warmup_epochs=o.warmup_epochs, warmup_start=o.warmup_start,
                                       peak=o.schedule_peak, end=o.schedule_end, per_step=o.per_step_schedule)
        # the backbone group: the freezable backbone layers (an adapter on top of them trains at the full rate)
        layer_params = ({id(p) for layer in self.model.backbone.layers().values() for p in layer.parameters()}
                        if hasattr(getattr(self.model, "backbone", None), "layers") else set())
        backbone = [p for p in self.model.parameters() if id(p) in layer_params]
        rest = [p for p in self.model.parameters() if id(p) not in layer_params]
        self.optimizer = torch.optim.SGD(
            [{"params": rest, "lr": o.base_lr, "initial_lr": o.base_lr, "name": "grader"},
             {"params": backbone, "lr": o.base_lr * o.backbone_lr_mult,
              "initial_lr": o.base_lr * o.backbone_lr_mult, "name": "backbone"}],
            lr=o.base_lr, momentum=o.momentum, weight_decay=o.weight_decay)
        self.precision = self._resolve_precision(cfg.precision)
        self.state = TrainState()
        self._ddp: torch.nn.Module | None = None
        self._ddp_layers: frozenset[int] | None = None
        self.show_progress = self.is_main if show_progress is None else (show_progress and self.is_main)
        self.batches_per_epoch = d.pairs_per_epoch // (o.batch_size * self.world)
        if self.batches_per_epoch < 1:
            raise TrackerError(f"data.pairs_per_epoch={d.pairs_per_epoch} is smaller than batch_size x world "
                               f"({o.batch_size} x {self.world}); allowed: >= {o.batch_size * self.world}")
        self.last_checkpoint: Path | None = None
        self._tb = None
        if resume is not None:
            self.load_checkpoint(Path(resume))

    # -- setup helpers ----------------------------------------------------------------------------------------
    def _resolve_precision(self, precision: str) -> str:
        if precision == "auto":
            if self.device.type == "cuda":
                return "amp"
            return "bf16" if bf16_supported() else "fp32"
        if precision == "amp" and self.device.type != "cuda":
            raise TrackerError("precision='amp' needs CUDA; allowed on CPU: auto, fp32, bf16")
        return precision

    def _autocast(self):
        if self.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        if self.precision == "amp":
            return torch.autocast("cuda", dtype=torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16)
        return nullcontext()

    def _set_backbone_for_epoch(self, epoch: int) -> torch.nn.Module:
        o = self.cfg.optim
        layers = frozenset(o.backbone_train_layers) if epoch >= o.backbone_train_epoch else frozenset()
        if hasattr(self.model, "set_backbone_trainable") and layers != self._ddp_layers:
            extra = {"freeze_bn": True} if o.backbone_bn_frozen else {}
            self.model.set_backbone_trainable(set(layers), **extra)
            log.info("epoch %d: backbone layers trained: %s", epoch, sorted(layers) or "none (frozen)")
        if self.distributed and (self._ddp is None or layers != self._ddp_layers):
            # DDP registers its hooks for the parameters that need grad at wrap time: re-wrap on change.
            # The saliency map gets no gradient by design (SGDVIT_FACTS 7.1), hence find_unused_parameters.
            self._ddp = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.local_rank] if self.device.type == "cuda" else None,
                find_unused_parameters=True, broadcast_buffers=False)
        self._ddp_layers = layers
        return self._ddp if self.distributed else self.model

    def _batches(self, epoch: int) -> list[list[int]]:
        sampler = torch.utils.data.distributed.DistributedSampler(
            self.dataset, num_replicas=self.world, rank=self.rank, shuffle=True, seed=self.cfg.seed, drop_last=True)
        sampler.set_epoch(epoch)
        idx = list(sampler)
        bs = self.cfg.optim.batch_size
        return [idx[i * bs:(i + 1) * bs] for i in range(self.batches_per_epoch)]

    def _loader(self, batches: list[list[int]]):
        if not batches:
            return iter(())
        workers = self.cfg.data.workers
        # its own generator: creating an iterator draws a seed, which must not consume the global RNG
        # (the Gumbel noise and dropout use it), or a resumed run would diverge
        gen = torch.Generator().manual_seed(self.cfg.seed * 1000 + self.state.epoch)
        return iter(torch.utils.data.DataLoader(self.dataset, batch_sampler=batches, collate_fn=_collate,
                                                num_workers=workers, persistent_workers=False, generator=gen,
                                                prefetch_factor=2 if workers else None))

    # -- checkpoints ------------------------------------------------------------------------------------------
    def _rng_states(self) -> list[dict]:
        mine = {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}
        if torch.cuda.is_available():
            mine["cuda"] = torch.cuda.get_rng_state(self.device)
        if not self.distributed:
            return [mine]
        gathered: list[Any] = [None] * self.world
        dist.all_gather_object(gathered, mine)
        return gathered

    def save_checkpoint(self, name: str) -> Path | None:
        """Write run_dir/checkpoints/<name>.pt (rank 0) and refresh last.pt; every rank must call it."""
        rng = self._rng_states()
        if not self.is_main:
            return None
        blob = {
            "format": CHECKPOINT_FORMAT,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "state": dataclasses.asdict(self.state),
            "rng": rng,
            "world_size": self.world,
            "config": to_dict(self.cfg),
            "variant": getattr(getattr(self.model, "config", None), "variant", None),
        }
        path = self.run_dir / "checkpoints" / f"{name}.pt"
        tmp = path.with_suffix(".tmp")
        torch.save(blob, tmp)
        os.replace(tmp, path)
        last = self.run_dir / "checkpoints" / "last.pt"
        if path != last:
            torch.save(blob, last.with_suffix(".tmp"))
            os.replace(last.with_suffix(".tmp"), last)
        self.last_checkpoint = path
        log.info("checkpoint %s (epoch %d, batch %d, step %d)", path, self.state.epoch, self.state.batch_in_epoch,
                 self.state.global_step)
        return path

    def load_checkpoint(self, path: Path) -> None:
        """Restore everything `save_checkpoint` wrote; the run then continues exactly where it stopped."""
        if not path.is_file():
            raise TrackerError(f"--resume: checkpoint not found: {path}")
        blob = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
            raise TrackerError(f"--resume: {path} is not a training checkpoint (format {CHECKPOINT_FORMAT})")
        if blob.get("world_size", 1) != self.world:
            log.warning("resuming a %s-process run with %d processes: the data order changes",
                        blob.get("world_size"), self.world)
        self.model.load_state_dict(blob["model"])
        self.optimizer.load_state_dict(blob["optimizer"])
        # the learning rates come from the config being run (a resume may change them on purpose)
        o = self.cfg.optim
        for g in self.optimizer.param_groups:
            g["initial_lr"] = o.base_lr * (o.backbone_lr_mult if g.get("name") == "backbone" else 1.0)
        self.state = TrainState(**blob["state"])
        rng = blob["rng"][min(self.rank, len(blob["rng"]) - 1)]
        torch.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])
        if "cuda" in rng and torch.cuda.is_available():
            torch.cuda.set_rng_state(rng["cuda"], self.device)
        log.info("resumed from %s: epoch %d, batch %d, step %d", path, self.state.epoch, self.state.batch_in_epoch,
                 self.state.global_step)

    # -- one step -----------------------------------------------------------------------------------------------
    def _set_lr(self, epoch_float: float) -> float:
        for g in self.optimizer.param_groups:
            g["lr"] = group_lr(self.schedule, epoch_float, g["initial_lr"])
        return self.optimizer.param_groups[0]["lr"]

    def train_step(self, net: torch.nn.Module, batch: dict[str, torch.Tensor]) -> tuple[bool, dict[str, float]]:
        """Forward, backward, clip and step; returns (stepped, loss terms). Skips a non-finite / huge loss."""
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        # BatchNorm statistics move in the forward pass: keep a copy so that a skipped step changes nothing
        buffers = {k: b.detach().clone() for k, b in self.model.named_buffers()}
        with self._autocast():
            out = net(batch["template"], batch["search"])
        losses = sgdvit_loss(out, batch, LossWeights(loc_l1=self.cfg.optim.loc_l1_weight,
                                                       log_size=self.cfg.optim.log_size_weight))
        if self.teacher is not None:
            with self._autocast():
                targets = self.teacher.targets(batch["template"], batch["search"])
            d = self.cfg.distill
            losses.update(distill_loss(out, batch, targets, d.map_weight, d.box_weight, d.agree_iou))
            losses["total"] = losses["total"] + losses["distill"]
        loss = losses["total"]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        params = [p for p in self.model.parameters() if p.grad is not None]
        if self.cfg.optim.grad_clip > 0 and params:
            grad_norm = torch.nn.utils.clip_grad_norm_(params, self.cfg.optim.grad_clip)
        else:
            grad_norm = torch.zeros(())
        loss_value = float(loss.detach())
        ok = math.isfinite(loss_value) and loss_value <= self.cfg.optim.max_loss and bool(torch.isfinite(grad_norm))
        if self.distributed:  # every rank must take the same decision or the weights diverge
            flag = torch.tensor([1.0 if ok else 0.0], device=self.device)
            dist.all_reduce(flag, op=dist.ReduceOp.MIN)
            ok = bool(flag.item() > 0.5)
        if ok:
            self.optimizer.step()
            if self.distributed:
                self._average_buffers()
        else:
            self.optimizer.zero_grad(set_to_none=True)
            with torch.no_grad():
                for k, b in self.model.named_buffers():
                    b.copy_(buffers[k])
        terms = {k: float(v.detach()) for k, v in losses.items()}
        terms["grad_norm"] = float(grad_norm)
        return ok, terms

    def _average_buffers(self) -> None:
        # each rank's BatchNorm running statistics saw only its own batch: average them so that every rank
        # holds the same model (and the statistics approximate the global batch)
        with torch.no_grad():
            for b in self.model.buffers():
                if b.is_floating_point():
                    dist.all_reduce(b)
                    b.div_(self.world)

    # -- the loop ---------------------------------------------------------------------------------------------
    def fit(self, on_step: Callable[[Trainer, dict], None] | None = None) -> TrainSummary:
        o = self.cfg.optim
        t_start = time.perf_counter()
        wall_before = self.state.wall_s
        metrics = CsvLog(self.run_dir / "metrics.csv") if self.is_main else None
        self._open_tensorboard()
        stop = False
        pbar = None
        try:
            while self.state.epoch < o.epochs and not stop:
                epoch = self.state.epoch
                net = self._set_backbone_for_epoch(epoch)
                net.train()
                self.dataset.set_epoch(epoch)
                batches = self._batches(epoch)
                start = self.state.batch_in_epoch
                loader = self._loader(batches[start:])
                if self.show_progress:
                    from tqdm import tqdm

                    pbar = tqdm(total=len(batches), initial=start, desc=f"epoch {epoch + 1}/{o.epochs}",
                                mininterval=1.0 if sys.stderr.isatty() else 30.0, dynamic_ncols=True)
                epoch_losses: list[float] = []
                t_epoch = time.perf_counter()
                pairs_epoch = 0
                for b, batch in enumerate(loader, start=start):
                    lr = self._set_lr(epoch + b / len(batches))
                    corrupt = int(batch.pop("n_corrupt").sum())
                    if self.teacher is None:  # the distillation terms need them; the rest do not
                        batch.pop("negative", None)
                        batch.pop("box", None)
                    ok, terms = self.train_step(net, batch)
                    n_pairs = o.batch_size * self.world
                    corrupt = self._sum_across(corrupt)
                    self.state.corrupt_images += corrupt
                    self.state.steps_seen += 1
                    self.state.pairs_seen += n_pairs
                    pairs_epoch += n_pairs
                    if ok:
                        self.state.global_step += 1
                        epoch_losses.append(terms["total"])
                    else:
                        self.state.skipped_steps += 1
                        log.warning("step %d skipped: loss %.4g is not finite or above %.4g (skipped so far: %d)",
                                    self.state.steps_seen, terms["total"], o.max_loss, self.state.skipped_steps)
                    self.state.batch_in_epoch = b + 1
                    rate = pairs_epoch / max(time.perf_counter() - t_epoch, 1e-9)
                    row = {"step": self.state.global_step, "epoch": epoch + (b + 1) / len(batches), "lr": lr,
                           "pairs_per_s": rate, "skipped": self.state.skipped_steps, **terms}
                    if metrics is not None:
                        metrics.write(row)
                        self._tb_scalars(row)
                    if pbar is not None:
                        pbar.set_postfix(loss=f"{terms['total']:.3f}", lr=f"{lr:.2e}", pairs_s=f"{rate:.1f}")
                        pbar.update(1)
                    if on_step is not None:
                        on_step(self, row)
                    every = self.cfg.checkpoint_every_steps
                    if every and self.state.steps_seen % every == 0:
                        self.state.wall_s = wall_before + time.perf_counter() - t_start
                        self.save_checkpoint("last")
                    if o.max_steps and self.state.steps_seen >= o.max_steps:
                        stop = True
                        break
                    if o.max_wall_s and time.perf_counter() - t_start >= o.max_wall_s:
                        log.info("optim.max_wall_s=%g reached: stopping after step %d", o.max_wall_s,
                                 self.state.global_step)
                        stop = True
                        break
                if pbar is not None:
                    pbar.close()
                    pbar = None
                self.state.wall_s = wall_before + time.perf_counter() - t_start
                if stop and self.state.batch_in_epoch < len(batches):
                    self.save_checkpoint("last")
                    break
                self._end_epoch(epoch, epoch_losses, pairs_epoch, time.perf_counter() - t_epoch)
        finally:
            if pbar is not None:
                pbar.close()
            if self._tb is not None:
                self._tb.close()
        wall = wall_before + time.perf_counter() - t_start
        self.state.wall_s = wall
        best = self.run_dir / "checkpoints" / "best.pt"
        summary = TrainSummary(self.run_dir, self.state.global_step, self.state.skipped_steps,
                               self.state.corrupt_images, self.state.pairs_seen, wall,
                               self.state.pairs_seen / wall if wall > 0 else 0.0, self.state.best_score,
                               self.state.best_epoch, self.last_checkpoint, best if best.is_file() else None)
        if self.is_main:
            log.info("training done: %d steps (%d skipped), %d pairs in %.0f s (%.2f pairs/s), "
                     "%d corrupt images skipped", summary.global_step, summary.skipped_steps, summary.pairs_seen,
                     wall, summary.pairs_per_s, summary.corrupt_images)
        return summary

    def _sum_across(self, value: int) -> int:
        if not self.distributed:
            return value
        t = torch.tensor([value], dtype=torch.int64, device=self.device)
        dist.all_reduce(t)
        return int(t.item())

    def _end_epoch(self, epoch: int, losses: list[float], pairs: int, seconds: float) -> None:
        record = {"epoch": epoch + 1, "mean_loss": float(np.mean(losses)) if losses else math.nan,
                  "pairs": pairs, "seconds": seconds, "pairs_per_s": pairs / max(seconds, 1e-9),
                  "global_step": self.state.global_step, "skipped": self.state.skipped_steps,
                  "corrupt_images": self.state.corrupt_images}
        v = self.cfg.validation
        if (v.sequences or v.synthetic_sequences) and (epoch + 1) % v.every_epochs == 0:
            scores = None
            if self.is_main:
                scores = validate(self.model, v)
            if self.distributed:
                box = [scores]
                dist.broadcast_object_list(box, src=0)
                scores = box[0]
            record.update(scores or {})
        self.state.epoch = epoch + 1
        self.state.batch_in_epoch = 0
        self.state.history.append(record)
        path = self.save_checkpoint(f"epoch_{epoch + 1:03d}")
        score = record.get("val_score")
        if self.is_main and score is not None and score > self.state.best_score:
            self.state.best_score, self.state.best_epoch = float(score), epoch + 1
            import shutil

            shutil.copyfile(path, self.run_dir / "checkpoints" / "best.pt")
            log.info("new best checkpoint: epoch %d, validation score %.4f", epoch + 1, score)
            self.save_checkpoint("last")  # so that last.pt carries the best-score bookkeeping
        elif self.distributed and score is not None and score > self.state.best_score:
            self.state.best_score, self.state.best_epoch = float(score), epoch + 1
        if self.is_main:
            CsvLog(self.run_dir / "epochs.csv").write(record)
            log.info("epoch %d: %s", epoch + 1, ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                                          for k, v in record.items()))
            plot_loss_curve(self.run_dir / "metrics.csv", self.run_dir / "loss_curve.png")

    def _open_tensorboard(self) -> None:
        if not self.is_main:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is optional
            return
        self._tb = SummaryWriter(str(self.run_dir / "tensorboard"))

    def _tb_scalars(self, row: dict) -> None:
        if self._tb is not None:
            for k, v in row.items():
                if k != "step":
                    self._tb.add_scalar(f"train/{k}", v, row["step"])

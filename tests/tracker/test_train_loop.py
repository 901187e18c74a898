"""The training loop (tiny variant): exact resume, NaN steps skipped, corrupt images reported, outputs, CLI."""
from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from tracker.train.config import config_from_dict
from tracker.train.trainer import Trainer


def make_moving_box_sequences(root: Path, n_seq: int = 2, n_frames: int = 6) -> Path:
    """OTB-style folders of a bright box moving over noise (fast to generate, real JPEGs)."""
    rng = np.random.default_rng(0)
    for s in range(n_seq):
        seq = root / f"seq{s}"
        (seq / "img").mkdir(parents=True)
        lines = []
        for i in range(n_frames):
            img = rng.integers(0, 120, (120, 160, 3), dtype=np.uint8)
            x, y = 40 + 4 * i + 10 * s, 40 + 2 * i
            img[y:y + 20, x:x + 28] = (30, 200 - 40 * s, 240)
            cv2.imwrite(str(seq / "img" / f"{i + 1:06d}.jpg"), img)
            lines.append(f"{x},{y},28,20")
        (seq / "groundtruth_rect.txt").write_text("\n".join(lines) + "\n")
    return root


def tiny_config(tmp_path: Path, data_root: Path, **optim) -> TrainConfig:  # noqa: F821
    raw = {
        "run_dir": str(tmp_path / "run"), "seed": 7, "variant": "tiny", "precision": "fp32", "threads": 1,
        "data": {"pairs_per_epoch": 8, "datasets": [{"kind": "otb", "path": str(data_root), "frame_range": 3}]},
        "optim": {"epochs": 2, "batch_size": 2, "base_lr": 0.01, "backbone_train_epoch": 1, "warmup_epochs": 1,
                  **optim},
    }
    return config_from_dict(raw)


def _weights(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def test_four_steps_equal_two_plus_resume_plus_two(tmp_path):
    data = make_moving_box_sequences(tmp_path / "data")
    # 4 steps straight through: they cross the epoch boundary (4 batches of 2 per epoch? no: 8 pairs / 2 = 4)
    cfg = tiny_config(tmp_path / "a", data, max_steps=4, epochs=3)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, pairs_per_epoch=6))  # 3 batches/epoch
    full = Trainer(cfg, show_progress=False)
    full.fit()
    assert full.state.global_step == 4 and full.state.epoch == 1  # crossed into epoch 2 (backbone unfrozen)

    first = Trainer(dataclasses.replace(cfg, run_dir=str(tmp_path / "b"),
                                        optim=dataclasses.replace(cfg.optim, max_steps=2)), show_progress=False)
    first.fit()
    ckpt = tmp_path / "b" / "checkpoints" / "last.pt"
    assert ckpt.is_file() and first.state.global_step == 2
    resumed = Trainer(dataclasses.replace(cfg, run_dir=str(tmp_path / "b")), resume=ckpt, show_progress=False)
    assert resumed.state.global_step == 2 and resumed.state.batch_in_epoch == 2
    resumed.fit()
    assert resumed.state.global_step == 4
    a, b = _weights(full.model), _weights(resumed.model)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # and training did change the weights
    fresh = _weights(Trainer(dataclasses.replace(cfg, run_dir=str(tmp_path / "c")), show_progress=False).model)
    assert any(not torch.equal(a[k], fresh[k]) for k in a if a[k].is_floating_point())


class NaNOnSecondCall(torch.nn.Module):
    """Wraps a model; its second forward returns a NaN loc map (a blown-up step)."""

    def __init__(self, inner: torch.nn.Module) -> None:
        super().__init__()
        self.inner = inner
        self.calls = 0

    def set_backbone_trainable(self, layers) -> None:
        self.inner.set_backbone_trainable(layers)

    def forward(self, z, x):
        self.calls += 1
        out = self.inner(z, x)
        if self.calls == 2:
            out = dict(out, loc=out["loc"] * float("nan"))
        return out


def test_nan_loss_step_is_skipped_and_counted(tmp_path):
    from tracker.model import build_sgdvit

    data = make_moving_box_sequences(tmp_path / "data")
    cfg = tiny_config(tmp_path, data, max_steps=3)
    torch.manual_seed(0)
    model = NaNOnSecondCall(build_sgdvit("tiny"))
    seen = []
    trainer = Trainer(cfg, model=model, show_progress=False)
    trainer.fit(on_step=lambda t, row: seen.append(_weights(t.model)))
    assert trainer.state.skipped_steps == 1 and trainer.state.global_step == 2 and trainer.state.steps_seen == 3
    # the skipped step left every weight as it was, and nothing became NaN
    for k in seen[0]:
        assert torch.equal(seen[0][k], seen[1][k]), k
    assert all(torch.isfinite(v).all() for v in seen[2].values() if v.is_floating_point())
    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    assert [int(r["skipped"]) for r in rows] == [0, 1, 1]


def test_epoch_outputs_and_corrupt_images_reported(tmp_path):
    data = make_moving_box_sequences(tmp_path / "data", n_seq=1, n_frames=6)
    (data / "seq0" / "img" / "000003.jpg").write_bytes(b"broken")
    cfg = tiny_config(tmp_path, data, epochs=1)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, pairs_per_epoch=16))
    summary = Trainer(cfg, show_progress=False).fit()
    run = tmp_path / "run"
    assert summary.corrupt_images >= 1
    assert (run / "loss_curve.png").stat().st_size > 1000
    assert (run / "config.resolved.json").is_file() and (run / "checkpoints" / "epoch_001.pt").is_file()
    epochs = list(csv.DictReader((run / "epochs.csv").open()))
    assert len(epochs) == 1 and int(epochs[0]["corrupt_images"]) == summary.corrupt_images
    assert summary.pairs_per_s > 0 and summary.global_step == 8


def test_cli_reports_missing_dataset(tmp_path, capsys):
    from tracker.train.cli import main

    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"run_dir: {tmp_path / 'run'}\nvariant: tiny\ndata:\n  datasets:\n"
                   f"    - {{kind: otb, path: {tmp_path / 'missing'}}}\n")
    assert main(["--config", str(cfg)]) == 2
    assert "path not found" in capsys.readouterr().err
    cfg.write_text("optim: {momentum: 3}\n")
    assert main(["--config", str(cfg)]) == 2
    assert "optim.momentum=3 is out of range; allowed a number in 0..1" in capsys.readouterr().err


def test_shipped_configs_validate():
    from tracker.train.config import load_config

    root = Path(__file__).resolve().parents[2] / "config" / "train"
    files = sorted(root.glob("*.yaml"))
    assert files
    for f in files:
        cfg = load_config(f)
        assert cfg.data.datasets


def test_resume_rejects_non_checkpoint(tmp_path):
    from tracker.types import TrackerError

    data = make_moving_box_sequences(tmp_path / "data")
    bad = tmp_path / "x.pt"
    torch.save({"hello": 1}, bad)
    with pytest.raises(TrackerError, match="not a training checkpoint"):
        Trainer(tiny_config(tmp_path, data), resume=bad, show_progress=False)


def test_validation_keeps_best_checkpoint_and_cli_dispatch(tmp_path):
    from app.cli import main as followme

    data = make_moving_box_sequences(tmp_path / "data", n_seq=2, n_frames=5)
    cfg = tmp_path / "v.yaml"
    cfg.write_text(
        f"run_dir: {tmp_path / 'run'}\nvariant: tiny\nprecision: fp32\nthreads: 1\nseed: 3\n"
        f"data:\n  pairs_per_epoch: 4\n  datasets:\n    - {{kind: otb, path: {data}, frame_range: 2}}\n"
        f"optim:\n  epochs: 1\n  batch_size: 2\n"
        f"validation:\n  sequences: {data}\n  synthetic_sequences: 1\n  synthetic_frames: 3\n  precision: fp32\n")
    assert followme(["train", "--config", str(cfg), "--no-progress"]) == 0
    run = tmp_path / "run"
    assert (run / "checkpoints" / "best.pt").is_file()
    (row,) = list(csv.DictReader((run / "epochs.csv").open()))
    assert 0.0 <= float(row["val_score"]) <= 1.0
    assert {"val_seq0", "val_seq1", "val_real", "val_synthetic"} <= set(row)

"""The GPU recipes (config/train/gpu*.yaml) parse, and the same command runs on CPU with a tiny override:
a few steps, a wall-clock stop, and exported weights that load into the tracker."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from tracker.train.config import load_config

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name, variant", [("gpu.yaml", "mobile"), ("gpu_reference.yaml", "reference")])
def test_gpu_recipes_parse_and_fit_ten_minutes(name, variant):
    cfg = load_config(ROOT / "config" / "train" / name)
    assert cfg.variant == variant
    assert 0 < cfg.optim.max_wall_s <= 600  # one H100, within 10 minutes of wall clock
    assert cfg.data.workers >= 8 and cfg.precision == "auto"
    if variant == "mobile":
        assert cfg.init.endswith("tracker/weights/sgdvit_default.safetensors")  # trains the shipped weights further
    assert set(cfg.validation.include) == set(next(d for d in cfg.data.datasets if d.exclude).exclude)


def test_gpu_recipe_command_on_cpu_with_a_tiny_config(tmp_path):
    """`followme train --config <gpu recipe, made tiny> --export OUT` writes weights the tracker loads."""
    from tracker.inference import SGDViTTracker
    from tracker.train.cli import main

    raw = yaml.safe_load((ROOT / "config" / "train" / "gpu.yaml").read_text())
    raw.update(variant="tiny", init="", threads=1)
    raw["data"].update(workers=0, pairs_per_epoch=4, datasets=[{"kind": "synthetic", "n_scenes": 1}])
    raw["optim"].update(batch_size=2, epochs=3, backbone_train_layers=[1, 2, 3, 4, 5], max_wall_s=600)
    raw["validation"] = {"synthetic_sequences": 1, "synthetic_frames": 4, "every_epochs": 1}
    raw.pop("distill")  # the teacher needs ../shared (test_teacher_distill trains with it)
    cfg = tmp_path / "tiny_gpu.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    out = tmp_path / "weights.safetensors"
    assert main(["--config", str(cfg), "--run-dir", str(tmp_path / "run"), "--no-progress",
                 "--export", str(out)]) == 0
    trk = SGDViTTracker(checkpoint=out, precision="fp32")
    frame = np.random.default_rng(0).integers(0, 255, (120, 160, 3), np.uint8)
    trk.initialize(frame, (60, 40, 30, 30))
    assert trk.track(frame).ok


def test_max_wall_s_stops_with_a_checkpoint(tmp_path):
    from tracker.train.config import config_from_dict
    from tracker.train.trainer import Trainer

    cfg = config_from_dict({"run_dir": str(tmp_path), "variant": "tiny",
                            "data": {"pairs_per_epoch": 400, "datasets": [{"kind": "synthetic", "n_scenes": 1}]},
                            "optim": {"epochs": 5, "batch_size": 2, "max_wall_s": 1e-6}})
    summary = Trainer(cfg, show_progress=False).fit()
    assert summary.global_step == 1 and (tmp_path / "checkpoints" / "last.pt").is_file()

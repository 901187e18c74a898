"""Learning-rate schedule (reference values), strict config errors, the from-scratch loc-head init."""
from __future__ import annotations

import itertools
import math

import pytest

from tracker.train.config import TrainConfigError, config_from_dict
from tracker.train.schedule import ScheduleConfig, group_lr, multiplier

SYN = {"data": {"datasets": [{"kind": "synthetic"}]}}


def test_reference_schedule_values():
    cfg = ScheduleConfig()  # 100 epochs, 5 warm-up 0.005 -> 0.01, log decay to 1e-4
    assert math.isclose(group_lr(cfg, 0, 0.005), 0.0025)
    for e in range(5):  # x 2^(1/5) per warm-up epoch
        assert math.isclose(multiplier(cfg, e + 1) / multiplier(cfg, e), 2 ** 0.2, rel_tol=1e-9)
    assert math.isclose(group_lr(cfg, 5, 0.005), 0.005)  # grader peak
    assert math.isclose(group_lr(cfg, 99, 0.005), 5e-5)  # last epoch
    assert math.isclose(group_lr(cfg, 5, 0.0005), 0.0005)  # backbone at 0.1 x
    # per-epoch: constant within an epoch
    assert group_lr(cfg, 7.2, 0.005) == group_lr(cfg, 7.9, 0.005)


def test_per_step_schedule_is_smooth_and_ends_at_end():
    cfg = ScheduleConfig(epochs=4, warmup_epochs=0.5, warmup_start=0.001, peak=0.01, end=0.0005, per_step=True)
    assert math.isclose(multiplier(cfg, 0.0), 0.001)
    assert math.isclose(multiplier(cfg, 0.5), 0.01)
    assert math.isclose(multiplier(cfg, 4.0), 0.0005)
    values = [multiplier(cfg, k / 100) for k in range(401)]
    assert max(values) <= 0.01 + 1e-12
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(values[50:]))


@pytest.mark.parametrize("raw, message", [
    ({"optim": {"batch_size": 0}}, "optim.batch_size=0 is out of range; allowed an integer in 1..4096"),
    ({"optim": {"lr": 1}}, "unknown key optim.lr"),
    ({"optim": {"epochs": 2.5}}, "optim.epochs=2.5 is out of range; allowed an integer in 1..10000"),
    ({"variant": "huge"}, "variant='huge' is not allowed; allowed one of ['reference', 'mobile', 'tiny']"),
    ({"data": {"search_aug": {"blur": 2}}}, "data.search_aug.blur=2 is out of range; allowed a number in 0..1"),
    ({"optim": {"backbone_train_layers": [0, 3]}}, "optim.backbone_train_layers[0]=0 is out of range; allowed an integer in 1..5"),
])
def test_config_errors_name_key_value_and_range(raw, message):
    merged = {**SYN, **raw}
    if "data" in raw:
        merged["data"] = {**raw["data"], "datasets": [{"kind": "synthetic"}]}
    with pytest.raises(TrainConfigError) as err:
        config_from_dict(merged)
    assert message in str(err.value)


def test_config_requires_paths_and_datasets():
    with pytest.raises(TrainConfigError, match="data.datasets is empty"):
        config_from_dict({})
    with pytest.raises(TrainConfigError, match=r"data.datasets\[0\].path is required"):
        config_from_dict({"data": {"datasets": [{"kind": "otb"}]}})
    with pytest.raises(TrainConfigError, match="anno"):
        config_from_dict({"data": {"datasets": [{"kind": "crop511", "path": "x"}]}})


def test_loc_head_init_gives_boxes_of_the_requested_size():
    import torch

    from tracker.model import build_sgdvit
    from tracker.train.init import init_loc_head
    from tracker.train.losses import decode_boxes

    torch.manual_seed(0)
    model = build_sgdvit("tiny").eval()
    init_loc_head(model, 24.0)
    with torch.no_grad():
        out = model(torch.rand(1, 3, 127, 127) * 255, torch.rand(1, 3, 287, 287) * 255)
    boxes = decode_boxes(out["loc"])
    widths = (boxes[:, 2] - boxes[:, 0]).flatten()
    assert torch.all((widths > 40) & (widths < 56))

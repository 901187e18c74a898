"""tracker.checks and the configs that use it: strict (no '5', no True, no NaN), one message: key, value, allowed."""
from __future__ import annotations

import math

import pytest

from tracker.checks import check_choice, check_number
from tracker.config import SGDViTTrackerConfig, TrackerConfigError
from tracker.model.config import ModelConfigError, SGDViTConfig, make_config
from tracker.train.config import TrainConfigError, config_from_dict

SYN = {"data": {"datasets": [{"kind": "synthetic"}]}}


@pytest.mark.parametrize(
    ("value", "integer", "message"),
    [
        ("5", False, "k='5' is out of range; allowed a number in 0.0..10.0"),
        (True, False, "k=True is out of range; allowed a number in 0.0..10.0"),
        (math.nan, False, "k=nan is out of range; allowed a number in 0.0..10.0"),
        (11, False, "k=11 is out of range; allowed a number in 0.0..10.0"),
        (2.5, True, "k=2.5 is out of range; allowed an integer in 0..10"),
    ],
)
def test_check_number_refuses_with_key_value_and_range(value: object, integer: bool, message: str) -> None:
    lo, hi = (0, 10) if integer else (0.0, 10.0)
    with pytest.raises(TrackerConfigError) as info:
        check_number("k", value, lo, hi, TrackerConfigError, integer=integer)
    assert str(info.value) == message


def test_check_number_returns_the_number_and_takes_ints_for_floats() -> None:
    assert check_number("k", 3, 0.0, 10.0, TrackerConfigError) == 3.0
    assert isinstance(check_number("k", 3, 0.0, 10.0, TrackerConfigError), float)
    assert check_number("k", 3, 0, 10, TrackerConfigError, integer=True) == 3


def test_check_choice_compares_types_too() -> None:
    check_choice("k", "a", ("a", "b"), TrackerConfigError)
    for bad in ("c", 1):
        with pytest.raises(TrackerConfigError, match=r"is not allowed; allowed one of \['a', 'b'\]"):
            check_choice("k", bad, ("a", "b"), TrackerConfigError)
    with pytest.raises(TrackerConfigError, match=r"k=1 is not allowed; allowed one of \[True, False\]"):
        check_choice("k", 1, (True, False), TrackerConfigError)  # 1 == True, but it is not a bool


def test_tracking_step_config_is_strict() -> None:
    with pytest.raises(TrackerConfigError, match=r"lr='0.3' is out of range; allowed a number in 0.0..1.0"):
        SGDViTTrackerConfig.from_kwargs(lr="0.3")
    assert SGDViTTrackerConfig.from_kwargs(min_size_px=10).min_size_px == 10


def test_model_config_is_strict_and_the_presets_round_trip() -> None:
    with pytest.raises(ModelConfigError, match=r"dropout='0.1' is out of range; allowed a number in 0.0..1.0"):
        make_config("tiny", dropout="0.1")
    with pytest.raises(ModelConfigError, match=r"num_heads=4.0 is out of range; allowed an integer in 1..64"):
        make_config("tiny", num_heads=4.0)
    with pytest.raises(ModelConfigError, match=r"variant='huge' is not allowed; allowed one of"):
        make_config("huge")
    for name in ("reference", "mobile", "tiny"):
        config = make_config(name)
        assert SGDViTConfig.from_dict(config.to_dict()) == config  # as stored in checkpoint metadata


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"optim": {"per_step_schedule": "yes"}}, "optim.per_step_schedule='yes' is not allowed; allowed one of [True, False]"),
        ({"optim": {"momentum": "0.9"}}, "optim.momentum='0.9' is out of range; allowed a number in 0..1"),
        ({"seed": True}, "seed=True is out of range; allowed an integer in 0..2147483647"),
        ({"precision": 16}, "precision=16 is not allowed; allowed one of ['auto', 'fp32', 'bf16', 'amp']"),
    ],
)
def test_training_config_is_strict(raw: dict, message: str) -> None:
    with pytest.raises(TrainConfigError) as info:
        config_from_dict({**SYN, **raw})
    assert message in str(info.value)

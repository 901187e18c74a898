"""Bad inputs and bad configs raise typed errors naming what was expected and what was received."""
from __future__ import annotations

import pytest
import torch

from tracker.model import ModelConfigError, SGDViTConfig, build_sgdvit, make_config
from tracker.types import TrackerError


@pytest.fixture(scope="module")
def tiny():
    return build_sgdvit("tiny").eval()


@pytest.mark.parametrize("shape", [(1, 3, 128, 127), (1, 1, 127, 127), (3, 127, 127)])
def test_bad_template_shape_names_expected_and_received(tiny, shape):
    with pytest.raises(TrackerError) as info:
        tiny.template_features(torch.zeros(shape))
    assert "127" in str(info.value) and str(list(shape)) in str(info.value)


def test_bad_search_shape_and_dtype(tiny):
    tf = tiny.template_features(torch.zeros(1, 3, 127, 127))
    with pytest.raises(TrackerError, match=r"\[B,3,287,287\].*\[1, 3, 255, 255\]"):
        tiny.track_features(tf, torch.zeros(1, 3, 255, 255))
    with pytest.raises(TrackerError, match="torch.float32.*torch.uint8"):
        tiny.track_features(tf, torch.zeros(1, 3, 287, 287, dtype=torch.uint8))
    with pytest.raises(TrackerError, match="ndarray"):
        tiny.template_features(torch.zeros(1, 3, 127, 127).numpy())


def test_batch_mismatch_and_bad_template_tensor(tiny):
    tf = tiny.template_features(torch.zeros(2, 3, 127, 127))
    with pytest.raises(TrackerError, match="batch 2.*batch 3"):
        tiny.track_features(tf, torch.zeros(3, 3, 287, 287))
    with pytest.raises(TrackerError, match=r"\[B,32,6,6\].*\[1, 32, 5, 5\]"):
        tiny.track_features(torch.zeros(1, 32, 5, 5), torch.zeros(1, 3, 287, 287))


def test_template_batch_of_one_broadcasts(tiny):
    z = torch.rand(1, 3, 127, 127) * 255
    x = torch.rand(3, 3, 287, 287) * 255
    with torch.no_grad():
        tf = tiny.template_features(z)
        batched = tiny.track_features(tf, x)
        single = tiny.track_features(tf, x[1:2])
    assert batched["loc"].shape == (3, 4, 11, 11)
    assert torch.allclose(batched["loc"][1:2], single["loc"], atol=1e-5)


@pytest.mark.parametrize("key, value, fragment", [
    ("window_mode", "middle", "window_mode='middle'"),
    ("num_fine_windows", 10, "num_fine_windows=10 is not allowed; allowed one of [0, 3, 11, 16]"),
    ("num_heads", 3, "divisible"),
    ("dropout", 1.5, "dropout=1.5 is out of range; allowed a number in 0.0..1.0"),
    ("search_size_px", 255, "search_size_px=255 is out of range; allowed an integer in 287..287"),
])
def test_bad_config_values_name_key_value_and_range(key, value, fragment):
    with pytest.raises(ModelConfigError) as info:
        make_config("tiny", **{key: value})
    assert fragment in str(info.value)


def test_unknown_config_key_and_round_trip():
    with pytest.raises(ModelConfigError, match="unknown model config keys \\['bogus'\\]"):
        build_sgdvit("tiny", bogus=1)
    with pytest.raises(ModelConfigError, match="variant"):
        build_sgdvit("huge")
    cfg = make_config("tiny", window_mode="paper")
    assert SGDViTConfig.from_dict(cfg.to_dict()) == cfg
    assert build_sgdvit("reference").config == SGDViTConfig()

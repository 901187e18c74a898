"""Project checkpoints: safetensors with architecture + config metadata, strict loading, fp16 storage."""
from __future__ import annotations

import pytest
import torch
from safetensors.torch import save_file

from tracker import checkpoint
from tracker.model import build_sgdvit
from tracker.types import TrackerError


def _outputs(model):
    g = torch.Generator().manual_seed(3)
    z = torch.rand(1, 3, 127, 127, generator=g) * 255
    x = torch.rand(1, 3, 287, 287, generator=g) * 255
    with torch.inference_mode():
        return model.track_features(model.template_features(z), x)


def test_round_trip_is_exact_and_keeps_config_and_meta(tmp_path):
    torch.manual_seed(0)
    model = build_sgdvit("tiny", window_mode="paper").eval()
    path = checkpoint.save(model, tmp_path / "m.safetensors", extra_meta={"epoch": 3})
    loaded = checkpoint.load(path)
    assert loaded.config == model.config
    assert not loaded.training
    for k, v in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    meta = checkpoint.read_metadata(path)
    assert meta["architecture"] == "sgdvit" and meta["extra"] == {"epoch": 3}
    assert meta["config"]["window_mode"] == "paper"
    a, b = _outputs(model), _outputs(loaded)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_fp16_checkpoint_is_half_the_size_and_close(tmp_path):
    torch.manual_seed(0)
    model = build_sgdvit("tiny").eval()
    full = checkpoint.save(model, tmp_path / "fp32.safetensors")
    half = checkpoint.save(model, tmp_path / "fp16.safetensors", dtype=torch.float16)
    assert half.stat().st_size < 0.6 * full.stat().st_size
    loaded = checkpoint.load(half)
    assert loaded.backbone.layer1.conv.weight.dtype == torch.float32
    assert loaded.backbone.layer1.bn.num_batches_tracked.dtype == torch.long
    for k, v in model.state_dict().items():
        if v.is_floating_point():
            assert torch.allclose(loaded.state_dict()[k], v, rtol=2e-3, atol=1e-4), k


def test_variant_mismatch_and_foreign_files_are_clear_errors(tmp_path):
    path = checkpoint.save(build_sgdvit("tiny"), tmp_path / "tiny.safetensors")
    with pytest.raises(TrackerError, match="variant is 'tiny'; expected 'reference'"):
        checkpoint.load(path, variant="reference")
    foreign = tmp_path / "nano.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign), metadata={"architecture": "nanotrack"})
    with pytest.raises(TrackerError, match="architecture is 'nanotrack'; expected 'sgdvit'"):
        checkpoint.load(foreign)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 32)
    with pytest.raises(TrackerError, match="not a safetensors checkpoint"):
        checkpoint.load(junk)


def test_strict_state_check_names_keys_and_shapes():
    model = build_sgdvit("tiny")
    state = dict(model.state_dict())
    state["heads.cls2.weight"] = torch.zeros(1, 32, 5, 5)
    del state["heads.cls1.bias"]
    state["heads.cls3.weight"] = torch.zeros(2)
    with pytest.raises(TrackerError) as info:
        checkpoint.load_state_strict(model, state)
    text = str(info.value)
    assert "'heads.cls2.weight': checkpoint shape [1, 32, 5, 5] != model shape [1, 32, 3, 3]" in text
    assert "missing key 'heads.cls1.bias'" in text
    assert "unexpected key 'heads.cls3.weight' with shape [2]" in text


def test_reference_checkpoint_in_fp16_is_under_50_mb(tmp_path):
    model = build_sgdvit("reference")
    path = checkpoint.save(model, tmp_path / "ref16.safetensors", dtype=torch.float16)
    assert path.stat().st_size <= 50 * 1024 * 1024
    assert checkpoint.load(path, variant="reference").config.variant == "reference"

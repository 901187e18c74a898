"""Loading the authors' checkpoint layout: all 202 official names/shapes map 1:1, strictly, with clear errors."""
from __future__ import annotations

import re

import pytest
import torch

from tracker import checkpoint
from tracker.model import build_sgdvit
from tracker.types import TrackerError

LINE = re.compile(r"^(\S+)\s+\[([0-9, ]*)\]\s*$")


def _official_layout(path) -> dict[str, tuple[int, ...]]:
    out = {}
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        match = LINE.match(line)
        assert match, line
        dims = match.group(2).strip()
        out[match.group(1)] = tuple(int(d) for d in dims.split(",")) if dims else ()
    return out


def _random_state(layout: dict[str, tuple[int, ...]], prefix: str = "") -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    state = {}
    for key, shape in layout.items():
        if key.endswith("num_batches_tracked"):
            state[prefix + key] = torch.tensor(7, dtype=torch.long)
        elif key.endswith("running_var"):
            state[prefix + key] = torch.rand(shape, generator=g) + 0.5
        else:
            state[prefix + key] = torch.randn(shape, generator=g) * 0.02
    return state


@pytest.fixture
def layout(shared):
    return _official_layout(shared("reference/sgdvit_state_dict.txt"))


@pytest.mark.shared
def test_layout_file_has_202_entries_and_the_official_parameter_count(layout):
    assert len(layout) == 202
    learnable = sum(torch.Size(s).numel() for k, s in layout.items()
                    if not k.endswith(("running_mean", "running_var", "num_batches_tracked")))
    assert learnable == 23_579_978


@pytest.mark.shared
def test_mapping_table_is_a_bijection_onto_the_model(layout):
    model = build_sgdvit("reference")
    table = checkpoint.official_key_table(model.config)
    ours = model.state_dict()
    targets = [checkpoint.official_to_ours(k, table) for k in layout]
    assert None not in targets
    assert len(set(targets)) == 202 and set(targets) == set(ours)
    for key, target in zip(layout, targets):
        assert tuple(ours[target].shape) == layout[key], key


@pytest.mark.shared
def test_random_official_checkpoint_loads_strictly(layout, tmp_path):
    state = _random_state(layout, prefix="module.")
    path = tmp_path / "result.pth"
    torch.save({"epoch": 60, "state_dict": state, "optimizer": {}}, path)
    model = checkpoint.load_official(path)
    assert model.config.window_mode == "reference"
    assert not model.training
    ours = model.state_dict()
    table = checkpoint.official_key_table(model.config)
    for key, value in state.items():
        target = checkpoint.official_to_ours(key[len("module."):], table)
        assert torch.equal(ours[target], value.to(ours[target].dtype)), key
    # and back: the official-layout view of the model is the file's content
    back = checkpoint.official_state_dict(model)
    assert set(back) == set(layout)


@pytest.mark.shared
def test_missing_key_is_named(layout, tmp_path):
    state = _random_state(layout)
    del state["grader.layer2.layer5.0.weight"]
    with pytest.raises(TrackerError) as info:
        checkpoint.load_official_state_dict(build_sgdvit("reference"), state)
    text = str(info.value)
    assert "missing key 'grader.layer2.layer5.0.weight'" in text
    assert "[1, 256, 1, 1]" in text and "absent" in text


@pytest.mark.shared
def test_unexpected_key_is_named(layout):
    state = _random_state(layout)
    state["grader.layer2.layer13.0.weight"] = torch.zeros(3, 4)
    with pytest.raises(TrackerError) as info:
        checkpoint.load_official_state_dict(build_sgdvit("reference"), state)
    assert "unexpected key 'grader.layer2.layer13.0.weight' with shape [3, 4]" in str(info.value)


@pytest.mark.shared
def test_wrong_shape_names_key_and_both_shapes(layout):
    state = _random_state(layout)
    state["grader.layer2.layer5.0.weight"] = torch.zeros(256, 256, 1, 1)  # the e126fda layout
    with pytest.raises(TrackerError) as info:
        checkpoint.load_official_state_dict(build_sgdvit("reference"), state)
    text = str(info.value)
    assert "grader.layer2.layer5.0.weight" in text
    assert "[256, 256, 1, 1]" in text and "[1, 256, 1, 1]" in text


def test_unreadable_official_file(tmp_path):
    bad = tmp_path / "junk.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(TrackerError, match="cannot read"):
        checkpoint.load_official(bad)
    with pytest.raises(TrackerError, match="not found"):
        checkpoint.load_official(tmp_path / "absent.pth")

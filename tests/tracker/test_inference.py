"""SGDViTTracker pre/post-processing with a fake network, bad-input errors, NaN handling, checkpoints."""

from __future__ import annotations

import json
import logging
import math

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from tracker.checkpoint import read_metadata
from tracker.config import TrackerConfigError
from tracker.inference import DEFAULT_WEIGHTS, SGDViTTracker, crop_affine
from tracker.types import TrackerError

H, W = 240, 320


class FakeNet(nn.Module):
    """Same interface as SGDViT: a peak on one score cell, a box of `box_px` (crop pixels) there."""

    def __init__(self, cell: tuple[int, int] = (5, 5), box_px: float = 60.0, nan: bool = False) -> None:
        super().__init__()
        self.scale = nn.Parameter(torch.ones(1))  # gives the module a dtype to convert
        self.cell, self.box_px, self.nan = cell, box_px, nan
        self.seen_x: list[torch.Tensor] = []
        self.autocast_seen: list[bool] = []

    def template_features(self, z: torch.Tensor) -> torch.Tensor:
        assert z.shape == (1, 3, 127, 127) and z.dtype == self.scale.dtype
        return z.mean() * self.scale

    def track_features(self, zf: torch.Tensor, x: torch.Tensor) -> dict[str, torch.Tensor]:
        assert x.shape == (1, 3, 287, 287) and x.dtype == self.scale.dtype
        self.seen_x.append(x.clone())
        self.autocast_seen.append(torch.is_autocast_enabled("cpu"))
        i, j = self.cell
        cls1 = torch.zeros(1, 2, 11, 11)
        cls1[0, 1, i, j] = 8.0
        cls2 = torch.full((1, 1, 11, 11), -4.0)
        cls2[0, 0, i, j] = 4.0
        d = math.tanh(self.box_px / 2 / 143)
        loc = torch.full((1, 4, 11, 11), d)
        if self.nan:
            loc[0, 0, 3, 3] = float("nan")
        return {"loc": loc, "cls1": cls1, "cls2": cls2}


def _frame(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (H, W, 3), dtype=np.uint8)


def _tracker(net: nn.Module | None = None, **kw) -> SGDViTTracker:
    return SGDViTTracker(model=net or FakeNet(), precision="fp32", **kw)


def _reference_crop(img: np.ndarray, center, original_sz: float, model_sz: int, fill) -> np.ndarray:
    """The reference's pad-then-slice-then-resize crop, written out for comparison."""
    sz = round(original_sz)
    c = (sz + 1) / 2
    xmin = math.floor(center[0] - c + 0.5)
    ymin = math.floor(center[1] - c + 0.5)
    xmax, ymax = xmin + sz - 1, ymin + sz - 1
    lp, tp = max(0, -xmin), max(0, -ymin)
    rp, bp = max(0, xmax - img.shape[1] + 1), max(0, ymax - img.shape[0] + 1)
    padded = np.empty((img.shape[0] + tp + bp, img.shape[1] + lp + rp, 3), np.uint8)
    padded[:] = np.array(fill, np.uint8)
    padded[tp : tp + img.shape[0], lp : lp + img.shape[1]] = img
    patch = padded[ymin + tp : ymax + tp + 1, xmin + lp : xmax + lp + 1]
    return cv2.resize(patch, (model_sz, model_sz))


@pytest.mark.parametrize(
    "center,size", [((160.0, 120.0), 100.4), ((10.0, 230.0), 287.0), ((300.5, 5.2), 57.0)]
)
def test_warp_crop_matches_pad_slice_resize(center, size):
    img = cv2.GaussianBlur(_frame(1), (7, 7), 2)  # smooth so bilinear rounding differences stay tiny
    fill = tuple(float(v) for v in img.reshape(-1, 3).mean(axis=0))
    dst = np.empty((127, 127, 3), np.uint8)
    ours = crop_affine(img, center, size, 127, fill, dst)
    ref = _reference_crop(img, center, size, 127, tuple(round(v) for v in fill))
    assert ours is dst
    diff = np.abs(ours.astype(int) - ref.astype(int))
    assert np.median(diff) <= 1 and diff.mean() < 1.5


def test_peak_cell_moves_centre_by_stride_over_scale():
    net = FakeNet(cell=(5, 7))  # two cells right of centre: +32 crop px
    t = _tracker(net, window_influence=0.0)
    box = (140.0, 100.0, 40.0, 40.0)
    t.initialize(_frame(), box)
    res = t.track(_frame(2))
    s_z = math.sqrt((40 + 40) * (40 + 40))  # context 0.5 * (w + h) = 40 on each side
    scale_z = 127 / s_z
    assert res.ok and res.frame_index == 1
    cx, cy = res.box.center
    assert cx == pytest.approx(160.0 + 32 / scale_z, abs=1e-6)
    assert cy == pytest.approx(120.0, abs=1e-6)
    assert 0.0 <= res.score <= 1.0 and res.score > 0.95


def test_size_update_uses_learning_rate_and_clips_to_min_size():
    # predicted box 10 crop px is tiny -> size moves towards it by lr but never below min_size_px
    t = _tracker(FakeNet(box_px=10.0), lr=1.0, penalty_k=0.0, min_size_px=12.0)
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    res = t.track(_frame(3))
    assert res.box.w == pytest.approx(12.0) and res.box.h == pytest.approx(12.0)


def test_size_calibration_divides_the_heads_first_frame_size_error_out_of_its_later_sizes():
    # the box is 40 px = 63.5 crop px (s_z 80); the head reads the target 1.2x large on every frame, the first one
    # included. lr 0.4: the fused raw score here is 2.5, so the size moves all the way to the head's in one step
    for calibration, expect in ((0.0, 40.0 * 1.2), (1.0, 40.0), (0.5, 40.0 * 1.2 ** 0.5)):
        t = _tracker(FakeNet(cell=(5, 5), box_px=63.5 * 1.2), lr=0.4, penalty_k=0.0, size_calibration=calibration)
        t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
        assert t.track(_frame(4)).box.w == pytest.approx(expect, rel=0.01), calibration
    big = _tracker(FakeNet(cell=(5, 5), box_px=63.5 * 3.0), lr=0.4, penalty_k=0.0, size_calibration=1.0)
    big.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    assert big.track(_frame(4)).box.w == pytest.approx(40.0 * 3.0 / 1.5, rel=0.01)  # the bias is capped at 1.5x


def test_size_calibration_is_strict():
    with pytest.raises(TrackerConfigError, match="size_calibration"):
        _tracker(size_calibration=1.5)


def test_center_clipped_to_frame():
    t = _tracker(FakeNet(cell=(10, 10)), window_influence=0.0)
    t.initialize(_frame(), (290.0, 210.0, 28.0, 28.0))
    for _ in range(5):
        res = t.track(_frame())
    cx, cy = res.box.center
    assert cx <= W and cy <= H


def test_non_finite_output_is_a_failed_frame_not_a_nan_box(caplog):
    t = _tracker(FakeNet(nan=True))
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    with caplog.at_level(logging.WARNING):
        res = t.track(_frame(), timestamp_s=1.5)
    assert not res.ok and res.box is None and res.frame_index == 1 and res.timestamp_s == 1.5
    assert "non-finite" in res.reason and math.isfinite(res.score)
    t.model.nan = False
    res2 = t.track(_frame())
    assert res2.ok and res2.frame_index == 2 and all(math.isfinite(v) for v in res2.box.as_tuple())


def test_search_crop_goes_into_one_preallocated_buffer():
    net = FakeNet()
    t = _tracker(net)
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    buf_ptr = t._x_buf.ctypes.data
    tensor_ptr = t._x_tensor.data_ptr()
    t.track(_frame(4))
    t.track(_frame(5))
    assert t._x_buf.ctypes.data == buf_ptr and t._x_tensor.data_ptr() == tensor_ptr
    assert not torch.equal(net.seen_x[0], net.seen_x[1])


@pytest.mark.parametrize(
    "frame,match",
    [
        (np.zeros((0, 0, 3), np.uint8), "empty"),
        (np.zeros((H, W), np.uint8), "HxWx3"),
        (np.zeros((H, W, 4), np.uint8), "HxWx3"),
        (np.zeros((H, W, 3), np.float32), "uint8"),
        ([[1, 2, 3]], "numpy array"),
    ],
)
def test_bad_frames_raise(frame, match):
    t = _tracker()
    with pytest.raises(TrackerError, match=match):
        t.initialize(frame, (1, 1, 5, 5))
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    with pytest.raises(TrackerError, match=match):
        t.track(frame)


@pytest.mark.parametrize(
    "box,match",
    [
        ((10, 10, 0, 5), "positive width"),
        ((10, 10, 5, -1), "positive width"),
        ((W + 5, 10, 5, 5), "outside"),
        ((-20, -20, 10, 10), "outside"),
        ((1, 2, 3), "4 values"),
        ((1, 2, float("nan"), 3), "non-finite"),
    ],
)
def test_bad_boxes_raise(box, match):
    with pytest.raises(TrackerError, match=match):
        _tracker().initialize(_frame(), box)


def test_track_before_initialize_and_frame_size_change():
    t = _tracker()
    with pytest.raises(TrackerError, match="before initialize"):
        t.track(_frame())
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    with pytest.raises(TrackerError, match="frame size changed"):
        t.track(np.zeros((H + 2, W, 3), np.uint8))


def test_reinitialize_restarts_frame_index():
    t = _tracker()
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    t.track(_frame())
    t.track(_frame())
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    assert t.track(_frame()).frame_index == 1


def test_hyperparameters_are_strict():
    with pytest.raises(TrackerConfigError, match="unknown SGDViT tracker hyper-parameters"):
        _tracker(windw_influence=0.3)
    with pytest.raises(
        TrackerConfigError, match=r"window_influence=1.5 is out of range; allowed a number in 0.0..1.0"
    ):
        _tracker(window_influence=1.5)
    with pytest.raises(TrackerError, match="precision"):
        SGDViTTracker(model=FakeNet(), precision="fp16")
    assert _tracker().config.penalty_k == 0.08 and _tracker().config.lr == 0.32


def test_missing_default_weights_names_path(tmp_path, monkeypatch):
    missing = tmp_path / "weights" / "sgdvit_default.safetensors"
    monkeypatch.setattr("tracker.inference.DEFAULT_WEIGHTS", missing)
    with pytest.raises(TrackerError, match=r"sgdvit_default\.safetensors.*followme train"):
        SGDViTTracker(precision="fp32")
    with pytest.raises(TrackerError, match="checkpoint not found"):
        SGDViTTracker(checkpoint=tmp_path / "nope.safetensors", precision="fp32")


def test_bf16_falls_back_to_fp32_with_warning(monkeypatch, caplog):
    monkeypatch.setattr("tracker.inference.bf16_supported", lambda: False)
    with caplog.at_level(logging.WARNING):
        t = SGDViTTracker(model=FakeNet(), precision="bf16")
    assert t.precision == "fp32" and not t._autocast()._enabled
    assert any("bf16" in r.message for r in caplog.records)
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    t.track(_frame())
    assert t.model.autocast_seen == [False]


def test_bf16_runs_the_network_under_autocast(monkeypatch):
    monkeypatch.setattr("tracker.inference.bf16_supported", lambda: True)
    t = SGDViTTracker(model=FakeNet(), precision="bf16")
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    assert t.track(_frame()).ok
    assert t.model.autocast_seen == [True]


def test_tiny_model_checkpoint_round_trip_tracks(tmp_path):
    from tracker.checkpoint import save
    from tracker.model import build_sgdvit

    torch.manual_seed(0)
    path = save(build_sgdvit("tiny"), tmp_path / "tiny.safetensors")
    t = SGDViTTracker(checkpoint=path, precision="fp32")
    t.initialize(_frame(), (140.0, 100.0, 40.0, 40.0))
    for k in range(1, 3):
        res = t.track(_frame(k))
        assert res.ok and res.frame_index == k
        assert all(math.isfinite(v) for v in res.box.as_tuple())
        assert 0.0 <= res.score <= 1.0 and math.isfinite(t.last_raw_score)


def test_training_checkpoint_pt_loads(tmp_path):
    from tracker.model import build_sgdvit

    torch.manual_seed(1)
    model = build_sgdvit("tiny")
    path = tmp_path / "last.pt"
    torch.save(
        {"model": model.state_dict(), "optimizer": {}, "variant": "tiny", "rng": [np.random.get_state()]},
        path,
    )
    t = SGDViTTracker(checkpoint=path, precision="fp32")
    ref = model.state_dict()
    got = t.model.state_dict()
    assert all(torch.equal(ref[k], got[k]) for k in ref)


def test_warm_up_runs_the_calls_then_forgets_the_throwaway_frame() -> None:
    net = FakeNet()
    trk = _tracker(net)
    trk.warm_up((H, W))
    assert len(net.seen_x) >= 4  # three steps and a search went through the network
    with pytest.raises(TrackerError, match="before initialize"):
        trk.track(_frame())
    trk.initialize(_frame(), (100, 80, 40, 30))
    assert trk.track(_frame(1)).frame_index == 1  # counted from the real lock-on


def test_warm_up_refuses_a_frame_too_small_to_track() -> None:
    with pytest.raises(TrackerError, match="frame_hw"):
        _tracker().warm_up((10, 10))


def test_the_shipped_weights_carry_their_tracking_step_and_the_sidecar_says_the_same():
    stored = read_metadata(DEFAULT_WEIGHTS)["extra"]["tracking"]
    sidecar = json.loads(DEFAULT_WEIGHTS.with_suffix(".json").read_text())["tracking"]
    assert stored == {k: v for k, v in sidecar.items() if k in stored} and set(stored) <= set(sidecar)
    assert stored["size_calibration"] == 0.6  # chosen on the held-back videos (docs/training.md § The box's size)
    config = SGDViTTracker(precision="fp32").config
    assert config.size_calibration == 0.6 and config.window_influence == 0.35 and config.cls2_weight == 0.0
    assert SGDViTTracker(precision="fp32", size_calibration=0.0).config.size_calibration == 0.0  # a station's wins

"""The `mobile` SGDViT variant: NanoTrack v2's MobileNetV3-small backbone, its strict key mapping, agreement
with NanoTrack's ONNX backbone, the feature geometry the SGDViT blocks get, and the inference twin."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import shared_path
from tracker.model import build_sgdvit
from tracker.model.config import ModelConfigError, make_config
from tracker.model.mobile_backbone import (
    LAYER_GROUPS,
    load_nanotrack_backbone,
    nanotrack_key_table,
    read_nanotrack_state,
)
from tracker.types import TrackerError

NANO_DIR = "models/nanotrack_v2"


@pytest.fixture(scope="module")
def nano_state() -> dict[str, torch.Tensor]:
    return read_nanotrack_state(shared_path(f"{NANO_DIR}/nanotrackv2.pth"))


@pytest.fixture(scope="module")
def mobile(nano_state) -> torch.nn.Module:
    torch.manual_seed(0)
    model = build_sgdvit("mobile")
    load_nanotrack_backbone(model, nano_state)
    return model.eval()


def test_config_preset_and_limits():
    cfg = make_config("mobile")
    assert cfg.backbone == "mobilenetv3" and cfg.variant == "mobile"
    assert cfg.backbone_channels[-1] == cfg.embed_dim
    with pytest.raises(ModelConfigError, match="stage widths are fixed"):
        make_config("mobile", backbone_channels=[16, 24, 40, 64, 128])
    with pytest.raises(ModelConfigError, match="backbone='resnet'"):
        make_config("mobile", backbone="resnet")
    assert make_config("reference").backbone == "alexnet"


@pytest.mark.shared
def test_key_table_covers_every_backbone_tensor_one_to_one(nano_state):
    model = build_sgdvit("mobile")
    table = nanotrack_key_table(model)
    theirs = {k for k in nano_state if k.startswith("backbone.")}
    assert set(table) == theirs  # every NanoTrack backbone key, and nothing else
    assert len(set(table.values())) == len(table)
    body = {k for k in model.state_dict() if k.startswith("backbone.body.")}
    assert set(table.values()) == body
    assert len(table) == 168


@pytest.mark.shared
def test_load_is_strict(nano_state):
    model = build_sgdvit("mobile")
    missing = {k: v for k, v in nano_state.items() if k != "backbone.features.8.conv.7.weight"}
    with pytest.raises(TrackerError, match=r"missing key 'backbone.features.8.conv.7.weight'"):
        load_nanotrack_backbone(model, missing)
    extra = dict(nano_state, **{"backbone.features.9.conv.0.weight": torch.zeros(1)})
    with pytest.raises(TrackerError, match="unexpected key 'backbone.features.9.conv.0.weight'"):
        load_nanotrack_backbone(model, extra)
    bad = dict(nano_state, **{"backbone.features.0.0.weight": torch.zeros(8, 3, 3, 3)})
    with pytest.raises(TrackerError, match=r"NanoTrack shape \[8, 3, 3, 3\] != model shape \[16, 3, 3, 3\]"):
        load_nanotrack_backbone(model, bad)
    with pytest.raises(TrackerError, match="no MobileNetV3 backbone"):
        load_nanotrack_backbone(build_sgdvit("tiny"), nano_state)
    with pytest.raises(TrackerError, match="not found"):
        read_nanotrack_state("/nonexistent/nanotrackv2.pth")


@pytest.mark.shared
def test_weights_are_copied(mobile, nano_state):
    sd = mobile.state_dict()
    for theirs, ours in nanotrack_key_table(mobile).items():
        assert torch.equal(sd[ours], nano_state[theirs].to(sd[ours].dtype)), ours


@pytest.mark.shared
def test_backbone_matches_nanotrack_onnx(mobile):
    ort = pytest.importorskip("onnxruntime")
    sess = ort.InferenceSession(str(shared_path(f"{NANO_DIR}/nanotrack_backbone_sim.onnx")),
                                providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    x = (rng.random((1, 3, 255, 255)) * 255).astype(np.float32)
    expected = sess.run(None, {sess.get_inputs()[0].name: x})[0]
    with torch.no_grad():
        _, high = mobile.backbone.body(torch.from_numpy(x))
    assert high.shape == (1, 48, 16, 16)
    err = float(np.abs(high.numpy() - expected).max())
    assert err <= 1e-4 * max(1.0, float(np.abs(expected).max())), err


@pytest.mark.shared
def test_feature_geometry_matches_the_reference_blocks(mobile):
    with torch.no_grad():
        zf = mobile.backbone(torch.rand(2, 3, 127, 127) * 255)
        xf = mobile.backbone(torch.rand(2, 3, 287, 287) * 255)
        out = mobile(torch.rand(2, 3, 127, 127) * 255, torch.rand(2, 3, 287, 287) * 255)
    c = mobile.config.embed_dim
    assert zf.shape == (2, c, 6, 6) and xf.shape == (2, c, 26, 26)
    assert out["loc"].shape == (2, 4, 11, 11) and out["cls1"].shape == (2, 2, 11, 11)
    assert out["cls2"].shape == (2, 1, 11, 11) and out["saliency"].shape == (2, 1, 16, 16)


@pytest.mark.shared
def test_feature_adapter_is_spatially_aligned(mobile):
    """A bright spot moved by 8 px in the search crop moves the adapter's response by one cell."""
    def peak(shift_px: int) -> tuple[int, int]:
        x = torch.full((1, 3, 287, 287), 110.0)
        c = 143 + shift_px
        x[:, :, c - 6:c + 6, c - 6:c + 6] = 250.0
        with torch.no_grad():
            f = mobile.backbone(x)
        energy = (f - f.mean(dim=(2, 3), keepdim=True)).abs().sum(1)[0]
        idx = int(energy.argmax())
        return divmod(idx, energy.shape[-1])

    r0, c0 = peak(0)
    r1, c1 = peak(16)
    assert (r1 - r0, c1 - c0) == (2, 2)
    assert 10 <= r0 <= 15 and 10 <= c0 <= 15  # crop centre 143 px ~ cell 12.9 (cells at 40 + 8k)


@pytest.mark.shared
def test_inference_twin_matches_in_fp32_and_bf16(mobile):
    torch.manual_seed(1)
    z = torch.rand(1, 3, 127, 127) * 255
    x = torch.rand(1, 3, 287, 287) * 255
    with torch.no_grad():
        tf = mobile.template_features(z)
        mobile.use_inference_twin = False
        ref = mobile.track_features(tf, x)
        mobile.use_inference_twin = True
        fp32 = mobile.track_features(tf, x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf16 = mobile.track_features(tf, x)
    for key in ("loc", "cls1", "cls2"):
        scale = float(ref[key].abs().max()) + 1e-6
        assert float((fp32[key] - ref[key]).abs().max()) <= 1e-4 * scale + 1e-5, key
        assert float((bf16[key] - ref[key]).abs().max()) <= 0.1 * scale + 0.05, key


def test_backbone_freezing_groups_and_adapter_trains():
    model = build_sgdvit("mobile")
    model.set_backbone_trainable(set())
    model.train()
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert not any(n.startswith("backbone.body.") for n in trainable)
    assert any(n.startswith("backbone.adapter.") for n in trainable)
    assert not any(m.training for m in model.backbone.body.modules() if isinstance(m, torch.nn.BatchNorm2d))
    assert model.backbone.adapter.bn.training
    model.set_backbone_trainable({4, 5})
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    later = {f"backbone.body.features.{i}." for g in (4, 5) for i in LAYER_GROUPS[g]}
    assert {n for n in trainable if n.startswith("backbone.body.")} == {
        n for n, _ in model.named_parameters() if n.startswith(tuple(later))}
    assert model.backbone.body.features[8].training and not model.backbone.body.features[6].training


@pytest.mark.shared
def test_checkpoint_roundtrip_keeps_backbone(mobile, tmp_path):
    from tracker.checkpoint import load, save

    path = save(mobile, tmp_path / "m.safetensors", dtype=torch.float16)
    back = load(path, variant="mobile")
    assert back.config == mobile.config
    a = back.state_dict()["backbone.body.features.8.conv.7.weight"]
    b = mobile.state_dict()["backbone.body.features.8.conv.7.weight"].half().float()
    assert torch.equal(a, b)


def test_decoder_residual_choice():
    from tracker.model.filtering_transformer import SaliencyFilteringTransformer

    assert make_config("reference").decoder_residual == "tokens"  # the official code and weights
    assert make_config("mobile").decoder_residual == "encoder"  # the paper's Eq. 6
    with pytest.raises(ModelConfigError, match="decoder_residual='x'"):
        make_config("tiny", decoder_residual="x")
    torch.manual_seed(0)
    a = SaliencyFilteringTransformer(32, 4, 64, 0.0, 0.0, 50, "tokens").eval()
    b = SaliencyFilteringTransformer(32, 4, 64, 0.0, 0.0, 50, "encoder").eval()
    b.load_state_dict(a.state_dict())
    tokens, sal = torch.randn(1, 196, 32), torch.randn(1, 32, 16, 16)
    kv = a.template_kv(torch.randn(1, 32, 6, 6))
    out_a, out_b = a(tokens, 14, sal, kv), b(tokens, 14, sal, kv)
    assert not torch.allclose(out_a, out_b)
    # "encoder": the decoder residual is the encoder output t1
    t1 = a.norm1(tokens + a.attention(tokens + a.position(14, 14), sal.flatten(2).transpose(1, 2)
                                      + a.position(16, 16), sal.flatten(2).transpose(1, 2)))
    t = a.norm2(t1 + a.attention.attend(a.attention.project_q(t1), *kv))
    assert torch.allclose(out_b, a.norm3(t + a.ffn(t)), atol=1e-5)


def test_geometric_attention_init_reads_the_covered_cells():
    from tracker.train.init import init_geometric_attention

    torch.manual_seed(0)
    model = build_sgdvit("mobile")
    init_geometric_attention(model)
    ft = model.filtering_transformer
    x, y = torch.randn(1, 196, 128) * 0.5, torch.randn(1, 256, 128) * 0.5
    q = ft.attention.project_q(x + ft.position(14, 14))
    k, _ = ft.attention.project_kv(y + ft.position(16, 16), y)
    w = (q @ k.transpose(-1, -2) / 32 ** 0.5).softmax(-1)[0]
    errors = []
    for r in (3, 5, 7, 9):  # head cell r - 1.5 at crop pixel 39 + 16r; F_l cell k at 80 + 8k -> k ~ 2r - 5
        for head in range(4):
            row, col = divmod(int(w[head, r * 14 + r].argmax()), 16)
            errors += [abs(row - (2 * r - 5)), abs(col - (2 * r - 5))]
    assert max(errors) <= 2 and np.mean(errors) <= 1.0, errors  # random content adds some noise

"""Shapes of every SGDViT block for the reference variant, the 196 dynamic tokens and the parameter count."""
from __future__ import annotations

import pytest
import torch

from tracker.model import build_sgdvit
from tracker.model.adaption_embedding import valid_fine_counts


@pytest.fixture(scope="module")
def reference():
    torch.manual_seed(0)
    return build_sgdvit("reference").eval()


def test_reference_parameter_count_is_official(reference):
    assert sum(p.numel() for p in reference.parameters()) == 23_579_978
    assert len(reference.state_dict()) == 202


def test_every_block_output_shape(reference):
    m = reference
    z = torch.rand(2, 3, 127, 127) * 255
    x = torch.rand(2, 3, 287, 287) * 255
    with torch.no_grad():
        zf = m.backbone(z)
        xf = m.backbone(x)
        assert zf.shape == (2, 256, 6, 6)
        assert xf.shape == (2, 256, 26, 26)
        h = z
        for layer, side in zip(m.backbone.layers().values(), (29, 12, 10, 8, 6)):
            h = layer(h)
            assert h.shape[-1] == side
        kernel = m.saliency_mining.adjust(zf)
        adjusted = m.saliency_mining.adjust(xf)
        assert kernel.shape == (2, 384, 2, 2)
        assert adjusted.shape == (2, 384, 22, 22)
        f_l, saliency = m.saliency_mining(adjusted, kernel)
        assert f_l.shape == (2, 256, 16, 16)
        assert saliency.shape == (2, 1, 16, 16)
        assert (saliency >= 0).all()  # post-ReLU
        f_h = m.adjustment_sampling(adjusted)
        assert f_h.shape == (2, 256, 16, 16)
        tokens, mask, order = m.adaption_embedding(f_h, saliency)
        assert tokens.shape == (2, 196, 256)
        assert m.config.num_tokens == 196
        assert m.adaption_embedding.map_side == 14
        assert mask.shape == (2, 1, 16, 16)
        assert order.shape == (2, 16)
        tf = m.template_features(z)
        refined = m.filtering_transformer(tokens, 14, f_l, (tf.key, tf.value))
        assert refined.shape == (2, 196, 256)
        out = m.track_features(tf, x)
    assert out["loc"].shape == (2, 4, 11, 11)
    assert out["cls1"].shape == (2, 2, 11, 11)
    assert out["cls2"].shape == (2, 1, 11, 11)
    assert all(v.dtype == torch.float32 for v in out.values())


def test_forward_matches_template_then_track(reference):
    z = torch.rand(1, 3, 127, 127) * 255
    x = torch.rand(1, 3, 287, 287) * 255
    with torch.no_grad():
        joint = reference(z, x)
        split = reference.track_features(reference.template_features(z), x)
        raw = reference.track_features(reference.backbone(z), x)  # a bare zf tensor works too
    for key in ("loc", "cls1", "cls2"):
        # forward returns the extras, so it runs the eager twin; the split call runs the traced graph (plain
        # convs, not the eager twin's packed ones): equal to fp32 rounding
        assert torch.allclose(joint[key], split[key], atol=1e-5)
        assert torch.allclose(raw[key], split[key], atol=1e-5)
    assert joint["saliency"].shape == (1, 1, 16, 16)


def test_only_square_fine_counts_are_valid():
    assert valid_fine_counts() == [0, 3, 11, 16]


def test_depthwise_xcorr_is_the_per_channel_correlation():
    from tracker.model.saliency_mining import depthwise_xcorr

    torch.manual_seed(0)
    search = torch.randn(3, 5, 7, 7)
    kernel = torch.randn(3, 5, 2, 2)
    want = sum(search[:, :, i:i + 6, j:j + 6] * kernel[:, :, i:i + 1, j:j + 1] for i in range(2) for j in range(2))
    assert torch.allclose(depthwise_xcorr(search, kernel), want, atol=1e-5)
    shared = sum(search[:, :, i:i + 6, j:j + 6] * kernel[:1, :, i:i + 1, j:j + 1] for i in range(2) for j in range(2))
    assert torch.allclose(depthwise_xcorr(search.contiguous(memory_format=torch.channels_last), kernel[:1]),
                          shared, atol=1e-5)

"""The eval-time inference twin (folded BatchNorm, channels_last, pre-cast weights) matches the model."""
from __future__ import annotations

import pytest
import torch

from tracker.model import bf16_supported, build_sgdvit


def _io(seed: int = 4):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(1, 3, 127, 127, generator=g) * 255, torch.rand(1, 3, 287, 287, generator=g) * 255


def _plain(model, tf, x, **kw):
    model.use_inference_twin = False
    try:
        return model.track_features(tf, x, **kw)
    finally:
        model.use_inference_twin = True


def test_fp32_twin_matches_the_plain_graph_and_stays_out_of_the_state_dict():
    torch.manual_seed(0)
    model = build_sgdvit("tiny").eval()
    z, x = _io()
    keys = set(model.state_dict())
    with torch.inference_mode():
        tf = model.template_features(z)
        fast = model.track_features(tf, x, return_extras=True)
        slow = _plain(model, tf, x, return_extras=True)
    assert model._twins  # a twin was built and used
    assert set(model.state_dict()) == keys
    assert torch.equal(fast["window_order"], slow["window_order"])
    for key in ("loc", "cls1", "cls2"):
        assert torch.allclose(fast[key], slow[key], atol=1e-4, rtol=1e-4), key


def _tiny_tracked():
    """A tiny model, its template features, a search crop and the first output (no grad)."""
    torch.manual_seed(0)
    model = build_sgdvit("tiny").eval()
    z, x = _io()
    with torch.no_grad():
        tf = model.template_features(z)
        return model, tf, x, model.track_features(tf, x)


def test_twin_is_rebuilt_when_weights_change():
    model, tf, x, before = _tiny_tracked()
    with torch.no_grad():
        model.heads.cls2.bias.add_(1.0)  # in place, as an optimizer step would
        after = model.track_features(tf, x)
        plain = _plain(model, tf, x)
    assert torch.allclose(after["cls2"], before["cls2"] + 1.0, atol=1e-4)
    assert torch.allclose(after["cls2"], plain["cls2"], atol=1e-4)


def test_training_and_grad_mode_bypass_the_twin():
    model = build_sgdvit("tiny").eval()
    z, x = _io()
    out = model.track_features(model.template_features(z), x)  # grad enabled: the module itself runs
    assert out["loc"].requires_grad
    assert not model._twins


@pytest.mark.skipif(not bf16_supported(), reason="CPU has no native bf16 (AMX / AVX512-BF16)")
def test_model_cast_to_bf16_runs_with_bf16_inputs():
    torch.manual_seed(0)
    model = build_sgdvit("tiny").eval()
    z, x = _io()
    with torch.inference_mode():
        tf = model.template_features(z)
        ref = model.track_features(tf, x, return_extras=True)
    low_model = build_sgdvit("tiny")
    low_model.load_state_dict(model.state_dict())
    low_model = low_model.to(torch.bfloat16).eval()
    with torch.inference_mode():
        low_tf = low_model.template_features(z.bfloat16())
        low = low_model.track_features(low_tf, x.bfloat16(), window_order=ref["window_order"])
    for key in ("loc", "cls1", "cls2"):
        assert low[key].dtype == torch.float32
        assert (low[key] - ref[key]).abs().max() <= 0.05 * ref[key].abs().max() + 1e-3, key


def test_packed_convs_match_plain_convs_and_are_used():
    from torch import nn

    from tracker.model.inference import PackedConv2d, _packing_available

    if not _packing_available():
        pytest.skip("this torch build has no oneDNN weight packing")
    torch.manual_seed(0)
    conv = nn.Conv2d(16, 24, 3, padding=1, groups=2)
    packed = PackedConv2d(conv)
    x = torch.randn(1, 16, 11, 11).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        assert torch.allclose(packed(x), conv(x), atol=1e-5)
        assert torch.allclose(packed(x), conv(x), atol=1e-5)  # second call reuses the packed weight
    assert len(packed._packed) == 1
    model = build_sgdvit("tiny").eval()
    z, x = _io()
    with torch.inference_mode():
        model.track_features(model.template_features(z), x)
    twin = next(iter(model._twins.values()))[1]
    assert any(isinstance(m, PackedConv2d) for m in twin.modules())


def test_deconvolution_as_convolution_is_exact():
    from torch import nn

    from tracker.model.inference import deconv_as_conv

    torch.manual_seed(0)
    for groups in (1, 2):
        deconv = nn.ConvTranspose2d(8, 6, 3, groups=groups)
        x = torch.randn(2, 8, 5, 5)
        with torch.no_grad():
            assert torch.allclose(deconv_as_conv(deconv)(x), deconv(x), atol=1e-5)
    with pytest.raises(ValueError, match="stride-1"):
        deconv_as_conv(nn.ConvTranspose2d(4, 4, 3, stride=2))


def test_twin_is_rebuilt_when_a_weight_is_replaced_or_the_model_converted():
    """The twin check lists the model's tensors once (cached_weights_key); a parameter replaced by assignment, a
    new submodule or a conversion lists them again."""
    from torch import nn

    model, tf, x, before = _tiny_tracked()
    with torch.no_grad():
        bias = model.heads.cls2.bias
        model.heads.cls2.bias = nn.Parameter(bias.detach() + 2.0)  # replaced, not edited in place
        after = model.track_features(tf, x)
        assert torch.allclose(after["cls2"], before["cls2"] + 2.0, atol=1e-4)
        model.heads.cls2.bias.data = bias.detach() - 1.0  # the tensor under the parameter swapped
        swapped = model.track_features(tf, x)
        assert torch.allclose(swapped["cls2"], before["cls2"] - 1.0, atol=1e-4)
        model.double().float()  # a conversion
        converted = model.track_features(tf, x)
        assert torch.allclose(converted["cls2"], swapped["cls2"], atol=1e-4)

"""The eval-time inference twin (folded BatchNorm, channels_last, pre-cast weights) matches the model."""
from __future__ import annotations

import numpy as np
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


# --- the traced per-frame step (sgdvit.TrackGraph) ------------------------------------------------------------
def _graphs(model):
    twin = next(iter(model._twins.values()))[1]
    return twin._graphs


@pytest.mark.parametrize("variant", ["tiny", "reference"])
def test_traced_graph_matches_the_eager_twin_and_is_traced_once(variant):
    torch.manual_seed(0)
    model = build_sgdvit(variant).eval()
    z, x = _io()
    g = torch.Generator().manual_seed(9)
    x2 = torch.rand(1, 3, 287, 287, generator=g) * 255
    keys = set(model.state_dict())
    with torch.inference_mode():
        tf = model.template_features(z)
        model.use_traced_graph = False
        eager = [model.track_features(tf, xi, return_search_features=True) for xi in (x, x2)]
        model.use_traced_graph = True
        graph = [model.track_features(tf, xi, return_search_features=True) for xi in (x, x2)]
        assert len(_graphs(model)) == 1  # one trace serves every crop of that shape
        model.track_features(tf, x)  # without the search features: a graph of its own
        assert len(_graphs(model)) == 2
    assert set(model.state_dict()) == keys
    for e, t in zip(eager, graph):
        assert set(t) == {"loc", "cls1", "cls2", "search_features"}
        for key in e:
            assert t[key].dtype == e[key].dtype
            assert torch.allclose(t[key], e[key], atol=1e-4, rtol=1e-4), key
    # the second crop is another input, not a replay of the traced one (the window order etc. stay dynamic)
    assert not torch.allclose(graph[0]["cls1"], graph[1]["cls1"])


@pytest.mark.skipif(not bf16_supported(), reason="CPU has no native bf16 (AMX / AVX512-BF16)")
def test_traced_graph_under_bf16_autocast_keeps_the_eager_casts():
    """Traced under autocast, run with it off: the recorded casts reproduce the eager twin, the fp32 saliency
    projection included (its window order decides the gathers), to a bf16 rounding step."""
    torch.manual_seed(0)
    model = build_sgdvit("tiny").eval()
    z, x = _io()
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        tf = model.template_features(z)
        model.use_traced_graph = False
        eager = model.track_features(tf, x, return_extras=True)
        model.use_traced_graph = True
        graph = model.track_features(tf, x)
        again = model.track_features(tf, x)
    assert len(_graphs(model)) == 1
    for key in ("loc", "cls1", "cls2"):
        assert torch.equal(graph[key], again[key])
        scale = float(eager[key].abs().max())  # a random tiny model: the bf16 tolerance of the test above
        assert (graph[key] - eager[key]).abs().max() <= 0.05 * scale + 1e-3, key


@pytest.mark.skipif(not bf16_supported(), reason="CPU has no native bf16 (AMX / AVX512-BF16)")
def test_traced_graph_of_the_shipped_weights_agrees_to_a_bf16_step():
    """The product's path (shipped weights, bf16, the tracker's own crops of a target): graph and eager twin
    differ by one bf16 rounding step at most (plain vs oneDNN-packed convs). Random-noise crops are not used:
    their flat saliency maps make argmax near-ties, where one rounding step may pick another window."""
    from tracker.inference import SGDViTTracker
    from tracker.synthetic import synthetic_sequence

    frames, gt = synthetic_sequence(3, 6)
    tracker = SGDViTTracker()  # the shipped default weights, bf16 as in the product
    tracker.initialize(frames[0], tuple(gt[0]))
    model = tracker.model
    for frame, box in zip(frames[1:], gt[1:]):
        centre = (box[0] + box[2] / 2, box[1] + box[3] / 2)
        outs = []
        for graph in (False, True):
            model.use_traced_graph = graph
            outs.append(tracker._forward(frame, centre, 3.0 * max(box[2], box[3]) + 40, tracker._x_buf,
                                         tracker._x_tensor))
        for name, eager, traced in zip(("loc", "cls1", "cls2", "search_features"), *outs):
            scale = float(np.abs(eager).max())
            assert np.abs(traced - eager).max() <= 2 ** -6 * scale, name
    assert len(_graphs(model)) == 1


def test_extras_forced_orders_and_gumbel_noise_bypass_the_graph():
    model = build_sgdvit("tiny").eval()
    z, x = _io()
    with torch.inference_mode():
        tf = model.template_features(z)
        out = model.track_features(tf, x, return_extras=True)
        model.track_features(tf, x, window_order=out["window_order"])
        assert not _graphs(model)
        model.set_inference_gumbel(3)
        model.track_features(tf, x)
        assert not _graphs(model)  # random draws per call: never frozen into a trace
        model.set_inference_gumbel(None)
        model.track_features(tf, x)
        assert len(_graphs(model)) == 1


def test_graph_follows_weight_changes():
    model, tf, x, before = _tiny_tracked()
    with torch.inference_mode():
        model.track_features(tf, x)
    with torch.no_grad():
        model.heads.cls2.bias.add_(1.0)
    with torch.inference_mode():
        after = model.track_features(tf, x)  # a new twin, so a new trace of the new weights
    assert torch.allclose(after["cls2"], before["cls2"] + 1.0, atol=1e-4)


def test_a_failed_trace_falls_back_to_the_eager_twin_once(monkeypatch, caplog):
    calls = []

    def broken(*args, **kwargs):
        calls.append(1)
        raise RuntimeError("tracing is unavailable")

    monkeypatch.setattr(torch.jit, "trace", broken)
    model = build_sgdvit("tiny").eval()
    z, x = _io()
    with torch.inference_mode():
        tf = model.template_features(z)
        first = model.track_features(tf, x)
        second = model.track_features(tf, x)
        model.use_traced_graph = False
        plain = model.track_features(tf, x)
    assert len(calls) == 1  # not retried on every frame
    assert "could not be traced" in caplog.text and "tracing is unavailable" in caplog.text
    for key in ("loc", "cls1", "cls2"):
        assert torch.equal(first[key], plain[key]) and torch.equal(second[key], plain[key])

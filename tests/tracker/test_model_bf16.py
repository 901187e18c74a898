"""bf16 autocast of the per-frame path stays close to fp32, and the CPU capability probe answers.

The window order comes from an argmax over the saliency map, so near-ties may flip under bf16; the output
comparison therefore forces the fp32 order, and the saliency map itself is compared separately.
"""
from __future__ import annotations

import pytest
import torch

from tracker.model import bf16_supported, build_sgdvit


def test_bf16_probe_returns_a_bool():
    assert isinstance(bf16_supported(), bool)


@pytest.mark.skipif(not bf16_supported(), reason="CPU has no native bf16 (AMX / AVX512-BF16)")
def test_bf16_autocast_matches_fp32():
    torch.manual_seed(5)
    model = build_sgdvit("tiny").eval()
    g = torch.Generator().manual_seed(1)
    z = torch.rand(1, 3, 127, 127, generator=g) * 255
    x = torch.rand(1, 3, 287, 287, generator=g) * 255
    with torch.inference_mode():
        tf = model.template_features(z)
        ref = model.track_features(tf, x, return_extras=True)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model.track_features(tf, x, return_extras=True, window_order=ref["window_order"])
    sal_scale = ref["saliency"].abs().max().item()
    assert (low["saliency"] - ref["saliency"]).abs().max().item() <= 0.05 * sal_scale + 1e-3
    for key in ("loc", "cls1", "cls2"):
        assert low[key].dtype == torch.float32
        scale = ref[key].abs().max().item()
        err = (low[key] - ref[key]).abs().max().item()
        assert err <= 0.05 * scale + 1e-3, f"{key}: max abs diff {err} vs scale {scale}"

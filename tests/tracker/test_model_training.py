"""Training-mode behaviour of SGDViT (tiny variant): which parameters get gradients, backbone freezing."""
from __future__ import annotations

import pytest
import torch

from tracker.model import build_sgdvit
from tracker.types import TrackerError

# The saliency map M is used only through the hard mask -> window scores -> sort indices, which carry no
# gradient, and there is no loss on M (reference facts, pitfall 1): its 1x1 conv + BN(1) never learn.
NO_GRADIENT = {
    "saliency_mining.saliency_map_head.conv.weight",
    "saliency_mining.saliency_map_head.conv.bias",
    "saliency_mining.saliency_map_head.bn.weight",
    "saliency_mining.saliency_map_head.bn.bias",
}


def _batch(b: int = 2):
    torch.manual_seed(3)
    return torch.rand(b, 3, 127, 127) * 255, torch.rand(b, 3, 287, 287) * 255


def _loss(out):
    return out["loc"].square().mean() + out["cls1"].mean() + out["cls2"].mean()


def test_exactly_the_saliency_map_head_gets_no_gradient():
    model = build_sgdvit("tiny").train()
    z, x = _batch()
    out = model(z, x)
    _loss(out).backward()
    without = {n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0}
    assert without == NO_GRADIENT


def test_frozen_backbone_layers_get_no_gradient_and_keep_bn_stats():
    model = build_sgdvit("tiny")
    model.set_backbone_trainable({3, 4, 5})
    model.train()
    assert not model.backbone.layer1.bn.training and not model.backbone.layer2.bn.training
    assert model.backbone.layer3.bn.training
    before = model.backbone.layer1.bn.running_mean.clone()
    z, x = _batch()
    _loss(model(z, x)).backward()
    assert torch.equal(model.backbone.layer1.bn.running_mean, before)
    grads = {n: p.grad for n, p in model.named_parameters()}
    assert all(grads[n] is None for n in grads if n.startswith(("backbone.layer1.", "backbone.layer2.")))
    assert grads["backbone.layer3.conv.weight"] is not None
    assert model.trainable_backbone_layers == frozenset({3, 4, 5})
    model.set_backbone_trainable(set())
    model.train()
    assert not any(p.requires_grad for p in model.backbone.parameters())
    assert not any(m.training for layer in model.backbone.layers().values() for m in layer.modules())
    assert model.heads.training


def test_set_backbone_trainable_rejects_unknown_layers():
    with pytest.raises(TrackerError, match="subset"):
        build_sgdvit("tiny").set_backbone_trainable({0, 6})


def test_training_mask_is_sampled_with_gumbel_noise():
    model = build_sgdvit("tiny").train()
    torch.manual_seed(0)
    # a flat saliency map: without noise every row picks column 0; with Gumbel noise they spread out
    saliency = torch.zeros(1, 1, 16, 16)
    _tokens, mask, _order = model.adaption_embedding(torch.randn(1, 32, 16, 16), saliency)
    assert mask.argmax(-1).unique().numel() > 1
    model.eval()
    _, mask_eval, _ = model.adaption_embedding(torch.randn(1, 32, 16, 16), saliency)
    assert mask_eval.argmax(-1).unique().tolist() == [0]

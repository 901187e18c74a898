"""Losses: balanced CE, soft BCE, weighted IoU loss on decoded boxes, and their 1 / 1 / 2.4 sum."""
from __future__ import annotations

import math

import numpy as np
import torch

from tracker.train.labels import build_labels
from tracker.train.losses import (
    balanced_cross_entropy,
    decode_boxes,
    sgdvit_loss,
    soft_bce,
    weighted_iou_loss,
)


def _label_batch(box):
    lab = build_labels(box, np.random.default_rng(0))
    return {"label_cls1": torch.from_numpy(lab.cls1)[None], "label_cls2": torch.from_numpy(lab.cls2)[None],
            "label_loc": torch.from_numpy(lab.loc)[None], "label_loc_weight": torch.from_numpy(lab.loc_weight)[None]}


def test_balanced_ce_zero_logits_is_log2():
    label = torch.tensor([[[1, 0, -1, -2]]])
    assert math.isclose(float(balanced_cross_entropy(torch.zeros(1, 2, 1, 4), label)), math.log(2), rel_tol=1e-6)
    # positives only: half weight
    assert math.isclose(float(balanced_cross_entropy(torch.zeros(1, 2, 1, 2), torch.tensor([[[1, -1]]]))),
                        0.5 * math.log(2), rel_tol=1e-6)


def test_balanced_ce_weights_classes_equally():
    # one positive predicted right, three negatives predicted wrong: 0.5 * ~0 + 0.5 * ~10
    logits = torch.zeros(1, 2, 1, 4)
    logits[0, 1, 0, 0] = 10.0  # positive cell: fg high
    logits[0, 1, 0, 1:] = 10.0  # negatives: fg high (wrong)
    value = float(balanced_cross_entropy(logits, torch.tensor([[[1, 0, 0, 0]]])))
    assert math.isclose(value, 0.5 * 10.0, rel_tol=1e-3)


def test_soft_bce_zero_logits_is_log2():
    target = torch.rand(2, 11, 11)
    assert math.isclose(float(soft_bce(torch.zeros(2, 1, 11, 11), target)), math.log(2), rel_tol=1e-6)


def test_decode_recovers_the_box_at_every_cell():
    batch = _label_batch((100, 110, 180, 170))
    boxes = decode_boxes(batch["label_loc"])
    # cells within ~2 * 143 * atanh(0.99) of the box decode exactly (tanh round trip)
    assert torch.allclose(boxes[0, :, 5, 5], torch.tensor([100.0, 110.0, 180.0, 170.0]), atol=1e-2)
    assert torch.allclose(boxes[0, :, 2, 8], torch.tensor([100.0, 110.0, 180.0, 170.0]), atol=1e-2)


def test_iou_loss_hand_case():
    label = _label_batch((100, 100, 180, 160))
    pred = _label_batch((120, 100, 200, 160))
    w = label["label_loc_weight"]
    assert float(weighted_iou_loss(label["label_loc"], label["label_loc"], w)) < 1e-4
    # overlap 60 x 60 = 3600, union 2 * 4800 - 3600 = 6000 -> IoU 0.6 at every weighted cell
    value = float(weighted_iou_loss(pred["label_loc"], label["label_loc"], w))
    assert math.isclose(value, 0.4, abs_tol=1e-3)
    assert float(weighted_iou_loss(pred["label_loc"], label["label_loc"], torch.zeros_like(w))) == 0.0


def test_total_is_weighted_sum_and_differentiable():
    batch = _label_batch((111, 111, 175, 175))
    # a prediction near the target (boxes of positive size: IoU has a gradient there)
    loc = (batch["label_loc"] + 0.05 * torch.randn(1, 4, 11, 11, generator=torch.Generator().manual_seed(0)))
    loc = loc.clamp(-0.95, 0.95).requires_grad_(True)
    out = {"loc": loc, "cls1": torch.zeros(1, 2, 11, 11, requires_grad=True),
           "cls2": torch.zeros(1, 1, 11, 11, requires_grad=True)}
    terms = sgdvit_loss(out, batch)
    expected = 2.4 * terms["iou"] + terms["cls1"] + terms["cls2"]
    assert math.isclose(float(terms["total"].detach()), float(expected.detach()), rel_tol=1e-6)
    assert 0.0 < float(terms["iou"].detach()) < 0.5
    terms["total"].backward()
    assert torch.isfinite(loc.grad).all() and loc.grad.abs().sum() > 0


def test_loc_l1_term_has_gradient_where_iou_has_none():
    from tracker.train.losses import LossWeights

    batch = _label_batch((111, 111, 175, 175))
    # saturated raw outputs (|loc| > 1): the clamped decode gives 1 - IoU no gradient at all
    loc = torch.full((1, 4, 11, 11), -3.0, requires_grad=True)
    out = {"loc": loc, "cls1": torch.zeros(1, 2, 11, 11), "cls2": torch.zeros(1, 1, 11, 11)}
    sgdvit_loss(out, batch)["total"].backward()
    assert loc.grad is None or float(loc.grad.abs().sum()) == 0.0
    loc.grad = None
    terms = sgdvit_loss(out, batch, LossWeights(loc_l1=1.0))
    terms["total"].backward()
    assert float(loc.grad.abs().sum()) > 0 and "loc_l1" in terms
    # pred == label -> the L1 term is 0
    exact = sgdvit_loss({**out, "loc": batch["label_loc"]}, batch, LossWeights(loc_l1=1.0))
    assert float(exact["loc_l1"]) == 0.0


def test_log_size_term_measures_the_size_error_scale_free():
    from tracker.train.losses import LossWeights, weighted_log_size_loss

    batch = _label_batch((111, 111, 175, 175))  # a 64 x 64 px target
    label, weight = batch["label_loc"], batch["label_loc_weight"]
    assert float(weighted_log_size_loss(label, label, weight)) == 0.0
    # the same box 1.25x wider and 1.25x taller, same centre: log 1.25 per side, whatever the target's size
    for box, big in (((111, 111, 175, 175), (103, 103, 183, 183)), ((131, 131, 155, 155), (128, 128, 158, 158))):
        small_batch, big_batch = _label_batch(box), _label_batch(big)
        loss = weighted_log_size_loss(big_batch["label_loc"], small_batch["label_loc"], small_batch["label_loc_weight"])
        assert math.isclose(float(loss), 2 * math.log(1.25), rel_tol=1e-3), box
    # a box only too big loses little IoU but a clear log-size error, with a gradient towards the right size
    pred = _label_batch((103, 103, 183, 183))["label_loc"].clone().requires_grad_(True)
    out = {"loc": pred, "cls1": torch.zeros(1, 2, 11, 11), "cls2": torch.zeros(1, 1, 11, 11)}
    terms = sgdvit_loss(out, batch, LossWeights(log_size=2.0))
    assert "log_size" in terms and float(terms["log_size"].detach()) > 0.4
    assert float(terms["iou"].detach()) < 0.4  # 1 - IoU is 0.36 for the same error
    terms["total"].backward()
    assert torch.isfinite(pred.grad).all() and float(pred.grad.abs().sum()) > 0
    # off by default (the reference's loss)
    assert "log_size" not in sgdvit_loss({**out, "loc": pred.detach()}, batch)

"""Saliency adaption embedding: Gumbel mask, window scores and order, and the token layout (tiny variant)."""
from __future__ import annotations

import torch

from tracker.model import build_sgdvit
from tracker.model.adaption_embedding import (
    SaliencyAdaptionEmbedding,
    gumbel_hard_mask,
    window_order,
    window_scores,
)


def test_gumbel_mask_is_one_hot_over_width_and_differentiable():
    torch.manual_seed(1)
    m = torch.randn(3, 1, 16, 16, requires_grad=True)
    p = gumbel_hard_mask(m, tau=1.0, noise=True)
    assert torch.allclose(p.sum(dim=-1), torch.ones(3, 1, 16))
    assert torch.allclose(p.detach().round(), p.detach(), atol=1e-6)  # hard 0/1 values
    weights = torch.randn(16)
    (p * weights).sum().backward()
    assert m.grad is not None and m.grad.abs().sum() > 0


def test_gumbel_eval_mask_is_the_argmax_without_noise():
    m = torch.rand(2, 1, 16, 16)
    p = gumbel_hard_mask(m, noise=False)
    assert torch.equal(p.argmax(-1), m.argmax(-1))
    assert torch.equal(p, gumbel_hard_mask(m, noise=False))


def test_window_scores_sum_rows_per_window():
    mask = torch.zeros(1, 1, 16, 16)
    mask[0, 0, :, 5] = 1  # every row's one-hot in column 5 -> windows in window-column 1
    scores = window_scores(mask, 4)
    assert scores.shape == (1, 16)
    assert scores.sum() == 16
    assert scores.reshape(4, 4)[:, 1].tolist() == [4, 4, 4, 4]


def test_window_order_modes_and_ties():
    scores = torch.tensor([[0.0, 4, 0, 4, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 6]])
    ref = window_order(scores, "reference")[0].tolist()
    paper = window_order(scores, "paper")[0].tolist()
    assert ref[:3] == [0, 2, 5]  # lowest first, ties in raster order
    assert ref[-4:] == [4, 1, 3, 15]  # the most salient windows last (coarse)
    assert paper[:4] == [15, 1, 3, 4]  # paper: the most salient first (fine)


def _one_salient_window() -> torch.Tensor:
    """Rows 0..11 put one hit in each of windows 0..11; rows 12..15 all hit window 15 (score 4)."""
    saliency = torch.zeros(1, 1, 16, 16)
    for r in range(12):
        saliency[0, 0, r, (r % 4) * 4] = 1.0
    saliency[0, 0, 12:, 13] = 1.0
    return saliency


def _embedding(mode: str) -> SaliencyAdaptionEmbedding:
    emb = SaliencyAdaptionEmbedding(dim=8, num_fine=11, window_mode=mode, tau=1.0).eval()
    return emb


def test_tokens_are_fine_windows_verbatim_and_coarse_first():
    torch.manual_seed(2)
    emb = _embedding("reference")
    features = torch.randn(1, 8, 16, 16)
    saliency = _one_salient_window()
    with torch.no_grad():
        tokens, _, order = emb(features, saliency)
    token_map = tokens.reshape(1, 14, 14, 8)
    # fine windows follow the 5 coarse patches; fine window 0 of the order = lowest score, raster tie-break
    first_fine = int(order[0, 0])
    wr, wc = divmod(first_fine, 4)
    window = features[0, :, 4 * wr:4 * wr + 4, 4 * wc:4 * wc + 4]  # [C,4,4]
    # patch k of the 7x7 grid sits at (k // 7, k % 7); the fine window's four sub-patches are patches 5..8
    for sub, k in enumerate(range(5, 9)):
        pr, pc = divmod(k, 7)
        sr, sc = divmod(sub, 2)
        got = token_map[0, 2 * pr:2 * pr + 2, 2 * pc:2 * pc + 2].permute(2, 0, 1)
        want = window[:, 2 * sr:2 * sr + 2, 2 * sc:2 * sc + 2]
        assert torch.equal(got, want)
    assert int(order[0, -1]) == 15  # most salient window is coarse in reference mode
    # coarse patch 4 (the last coarse) is the conv of window 15
    coarse = emb.coarse_embed(features[:, :, 12:16, 12:16])[0]
    got = token_map[0, 0:2, 8:10].permute(2, 0, 1)
    assert torch.allclose(got, coarse, atol=1e-6)


def test_paper_mode_makes_the_salient_window_fine():
    emb = _embedding("paper")
    saliency = _one_salient_window()
    with torch.no_grad():
        _, _, order = emb(torch.randn(1, 8, 16, 16), saliency)
    assert int(order[0, 0]) == 15


def test_window_mode_is_recorded_in_the_config():
    assert build_sgdvit("tiny").config.window_mode == "reference"
    model = build_sgdvit("tiny", window_mode="paper")
    assert model.config.window_mode == "paper"
    assert model.adaption_embedding.window_mode == "paper"

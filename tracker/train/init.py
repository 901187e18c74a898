"""Initialisations that let the SGDViT heads and attention start learning from scratch on two CPU cores.

Both are deviations from the reference, which relied on its ImageNet backbone; `config/train/*.yaml` switch them
(`loc_init_px`, `geometric_attention_init`).
"""
from __future__ import annotations

import math

import torch


def init_loc_head(model: torch.nn.Module, box_half_px: float) -> None:
    """Start every cell's box as a (2 * box_half_px)-square around the cell (0 = keep the default init).

    With random init the decoded boxes are often inverted or far off, so the 1 - IoU loss is flat at 1 with no
    gradient and the regression never starts when training from scratch (deviation from the reference,
    which relied on its ImageNet backbone).
    """
    heads = getattr(model, "heads", None)
    conv = getattr(heads, "loc_out", None)
    if box_half_px <= 0 or not isinstance(conv, torch.nn.Conv2d):
        return
    with torch.no_grad():
        conv.weight.mul_(0.02)
        conv.bias.fill_(math.tanh(box_half_px / 143.0))


def init_geometric_attention(model: torch.nn.Module, strength: float = 3.0, sharpness: float = 8.0,
                             basis: int = 8, sigma_cells: float = 1.2) -> None:
    """Start the saliency filtering Transformer's first attention as a geometric read-out (training from scratch).

    The adaption embedding tiles its tokens in sort order, so where the heads' score map finds the target can
    only come through this attention and the learned position codes; from random codes that takes far more
    pairs than two CPU cores can see. Here each position code gets a "query" part, a smooth (RBF) code of the
    saliency-feature cell that the token's head cell covers (head cell i sits at crop pixel 63 + 16i and reads
    tokens i..i+3), and a "key" part, the RBF code of the cell itself; the q / k projections of the first
    `2 * basis` dims of every head read exactly those parts. So the attention starts out focused on the right
    cells of F_l and training only refines it. All weights stay free to learn; nothing is frozen.
    """
    ft = model.filtering_transformer
    att, pos = ft.attention, ft.position
    d, heads = att.dim, att.num_heads
    head_dim, half = d // heads, d // 2
    nb = min(basis, head_dim // 2, half // 2)
    offset_px = float(model.backbone.FEATURE_OFFSET_PX) + 40.0  # F_l cell k sits at crop pixel offset + 8k
    centres = torch.linspace(-1.0, 16.0, nb)

    def rbf(cell: float) -> torch.Tensor:
        e = torch.exp(-((cell - centres) ** 2) / (2 * sigma_cells**2))
        return e / e.norm().clamp_min(1e-6)

    gain = math.sqrt(sharpness * math.sqrt(head_dim)) / strength
    with torch.no_grad():
        for table in (pos.row_embed.weight, pos.col_embed.weight):
            table.normal_(0.0, 0.02)
            for i in range(table.shape[0]):
                table[i, :nb] = strength * rbf((63.0 - 24.0 + 16.0 * i - offset_px) / 8.0)
                table[i, nb:2 * nb] = strength * rbf(float(i))
        w_q, w_k = att.in_proj_weight[:d], att.in_proj_weight[d:2 * d]
        for h in range(heads):
            base = h * head_dim
            w_q[base:base + 2 * nb].zero_()
            w_k[base:base + 2 * nb].zero_()
            for j in range(nb):
                w_q[base + j, j] = gain  # column query code (position channels [0, half) are columns)
                w_q[base + nb + j, half + j] = gain  # row query code
                w_k[base + j, nb + j] = gain  # column key code
                w_k[base + nb + j, half + nb + j] = gain  # row key code

"""Saliency adaption embedding (paper Sec. III-B): dynamic tokens from the saliency map and F'_h.

M -> hard Gumbel-Softmax mask P (over the width axis) -> 4x4-cell windows scored by the sum of P ->
fine windows cut into 2x2 patches, coarse windows reduced by a 2x2 stride-2 conv -> a 14x14 token map (196).
"""
from __future__ import annotations

import math

import torch
from torch import nn

from tracker.model.blocks import ConvBNReLU

GRID_CELLS = 16  # the saliency map and F'_h are 16x16


def gumbel_hard_mask(saliency: torch.Tensor, tau: float = 1.0, noise: bool = True,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """Hard one-hot over the last (width) axis of `saliency`, with a straight-through gradient.

    With `noise` the one-hot is sampled (Gumbel-Softmax, as in training); without it the argmax is taken
    (first index among ties), which is what eval uses so inference is deterministic.
    """
    if noise:
        gumbels = -torch.empty_like(saliency).exponential_(generator=generator).log()
        logits = (saliency + gumbels) / tau
    else:
        logits = saliency / tau
    index = logits.argmax(dim=-1, keepdim=True)
    hard = torch.zeros_like(logits).scatter_(-1, index, 1.0)
    if not (torch.is_grad_enabled() and saliency.requires_grad):
        return hard
    soft = logits.softmax(dim=-1)
    return hard - soft.detach() + soft


def window_scores(mask: torch.Tensor, window: int) -> torch.Tensor:
    """L1 sum of `mask` [B,1,H,W] inside each window x window window, raster order -> [B, (H/w)*(W/w)]."""
    b, _, h, w = mask.shape
    blocks = mask.abs().reshape(b, h // window, window, w // window, window)
    return blocks.sum(dim=(2, 4)).reshape(b, -1)


def window_order(scores: torch.Tensor, mode: str) -> torch.Tensor:
    """Window indices, fine ones first. "reference": ascending score; "paper": descending. Ties: raster order.

    The integer-valued score is made unique (score * n + index) so the order does not depend on sort
    stability (also in an ONNX export, where sorting becomes TopK).
    """
    n = scores.shape[-1]
    index = torch.arange(n, dtype=scores.dtype, device=scores.device)
    sign = 1.0 if mode == "reference" else -1.0
    return torch.argsort(sign * scores.detach() * n + index, dim=-1)


def valid_fine_counts() -> list[int]:
    """Numbers of fine windows whose patches tile a square grid (16 windows, 4 patches per fine window)."""
    out = []
    for fine in range(17):
        patches = (16 - fine) + 4 * fine
        if math.isqrt(patches) ** 2 == patches:
            out.append(fine)
    return out


class SaliencyAdaptionEmbedding(nn.Module):
    """Turn F'_h [B,C,16,16] and M [B,1,16,16] into dynamic tokens [B, N, C] on a square map (N = 196)."""

    def __init__(self, dim: int, num_fine: int, window_mode: str, tau: float, window: int = 4) -> None:
        super().__init__()
        self.coarse_embed = ConvBNReLU(dim, dim, 2, stride=2)
        self.num_fine = num_fine
        self.num_coarse = (GRID_CELLS // window) ** 2 - num_fine
        self.window = window
        self.window_mode = window_mode
        self.tau = tau
        patches = self.num_coarse + 4 * num_fine
        self.grid_patches = math.isqrt(patches)
        if self.grid_patches ** 2 != patches:
            raise ValueError(f"num_fine={num_fine}: {patches} patches do not tile a square; "
                             f"allowed {valid_fine_counts()}")
        self.map_side = 2 * self.grid_patches
        # eval-mode Gumbel noise, as the authors' code samples it at inference too (None: noise-free argmax)
        self.inference_generator: torch.Generator | None = None

    def forward(self, features: torch.Tensor, saliency: torch.Tensor, order: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Return (tokens [B, map_side**2, C] in raster order of the token map, mask P, window order).

        `order` [B,16] (fine windows first) overrides the saliency-driven order, for analysis and tests.
        """
        b, c = features.shape[0], features.shape[1]
        w, nw = self.window, GRID_CELLS // self.window
        noise = self.training or self.inference_generator is not None
        generator = None if self.training else self.inference_generator
        mask = gumbel_hard_mask(saliency.float(), self.tau, noise=noise, generator=generator)
        if order is None:
            order = window_order(window_scores(mask.detach(), w), self.window_mode)

        # windows in NHWC: [B, 16, w, w, C], raster window order
        nhwc = features.permute(0, 2, 3, 1).reshape(b, nw, w, nw, w, c)
        windows = nhwc.permute(0, 1, 3, 2, 4, 5).reshape(b, nw * nw, w, w, c)
        batch_index = torch.arange(b, device=features.device).unsqueeze(1)
        ranked = windows[batch_index, order]  # [B, 16, w, w, C]

        parts = []
        if self.num_coarse:
            coarse = ranked[:, self.num_fine:].reshape(b * self.num_coarse, w, w, c).permute(0, 3, 1, 2)
            coarse = self.coarse_embed(coarse)  # [B*nc, C, 2, 2]
            parts.append(coarse.permute(0, 2, 3, 1).reshape(b, self.num_coarse, 2, 2, c))
        if self.num_fine:
            fine = ranked[:, : self.num_fine].reshape(b, self.num_fine, 2, 2, 2, 2, c)
            fine = fine.permute(0, 1, 2, 4, 3, 5, 6).reshape(b, self.num_fine * 4, 2, 2, c)
            parts.append(fine)
        patches = torch.cat(parts, dim=1) if len(parts) > 1 else parts[0]
        # tile the patches row-major on a g x g patch grid -> (2g) x (2g) token map
        g = self.grid_patches
        grid = patches.reshape(b, g, g, 2, 2, c).permute(0, 1, 3, 2, 4, 5)
        tokens = grid.reshape(b, (2 * g) ** 2, c)
        return tokens, mask, order

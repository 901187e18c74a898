"""Saliency filtering Transformer (paper Sec. III-C): dynamic tokens attend to F_l, then to the template.

One decoder layer, as in the official model: a single multi-head attention shared by both steps, post-norms,
an FFN, and DETR-style learned row/column position codes shared by the 16x16, 14x14 and 6x6 maps.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tracker.model.config import DECODER_RESIDUALS


class LearnedPosition2D(nn.Module):
    """pos(y, x) = [col_embed(x), row_embed(y)]: a `dim`-wide code per cell, tokens in raster order."""

    def __init__(self, dim: int, table_size: int) -> None:
        super().__init__()
        self.row_embed = nn.Embedding(table_size, dim // 2)
        self.col_embed = nn.Embedding(table_size, dim // 2)
        nn.init.uniform_(self.row_embed.weight)
        nn.init.uniform_(self.col_embed.weight)

    def forward(self, height: int, width: int, dtype: torch.dtype | None = None) -> torch.Tensor:
        """[height*width, dim], in `dtype` when given."""
        cols = self.col_embed.weight[:width]  # [W, d/2]
        rows = self.row_embed.weight[:height]  # [H, d/2]
        pos = torch.cat([cols.unsqueeze(0).expand(height, -1, -1), rows.unsqueeze(1).expand(-1, width, -1)],
                        dim=-1)
        pos = pos.reshape(height * width, -1)
        return pos if dtype is None else pos.to(dtype)


class SharedMultiheadAttention(nn.Module):
    """Multi-head attention with packed q/k/v projections (same parameters as torch's nn.MultiheadAttention).

    Batch-first [B, N, C]; the product is F.scaled_dot_product_attention. Keys/values can be projected once
    (`project_kv`) and reused, which is how the template branch is cached.
    """

    def __init__(self, dim: int, num_heads: int, dropout: float) -> None:
        super().__init__()
        self.dim = dim
        self.num_heads = num_heads
        self.dropout = dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.reshape(b, n, self.num_heads, self.dim // self.num_heads).transpose(1, 2)

    def project_q(self, query: torch.Tensor) -> torch.Tensor:
        d = self.dim
        return self._heads(F.linear(query, self.in_proj_weight[:d], self.in_proj_bias[:d]))

    def project_kv(self, key: torch.Tensor, value: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        d = self.dim
        k = F.linear(key, self.in_proj_weight[d:2 * d], self.in_proj_bias[d:2 * d])
        v = F.linear(value, self.in_proj_weight[2 * d:], self.in_proj_bias[2 * d:])
        return self._heads(k), self._heads(v)

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Projected heads [B,h,N,hd] -> output [B, Nq, C]."""
        if k.shape[0] != q.shape[0]:
            k = k.expand(q.shape[0], -1, -1, -1)
            v = v.expand(q.shape[0], -1, -1, -1)
        k, v = k.to(q.dtype), v.to(q.dtype)
        out = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0)
        b, _, n, _ = out.shape
        return self.out_proj(out.transpose(1, 2).reshape(b, n, self.dim))

    def forward(self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        return self.attend(self.project_q(query), *self.project_kv(key, value))


class FeedForward(nn.Module):
    """Linear - ReLU - dropout - Linear."""

    def __init__(self, dim: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.linear1 = nn.Linear(dim, hidden)
        self.linear2 = nn.Linear(hidden, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear2(self.dropout(F.relu(self.linear1(x))))


class SaliencyFilteringTransformer(nn.Module):
    """tokens (Q) x saliency features F_l (K,V) -> x template features (K,V) -> FFN, post-norm residuals.

    `decoder_residual` "tokens" (the official code and weights): the second residual starts again from the input
    tokens, so step 1 only shapes the query of step 2. "encoder" (the paper, Eq. 6: M5 = Norm(M_y + M4)): it
    starts from the encoder output, so what the tokens gathered from F_l reaches the heads.
    """

    def __init__(self, dim: int, num_heads: int, ffn_dim: int, dropout: float, attn_dropout: float,
                 pos_table_size: int, decoder_residual: str = "tokens") -> None:
        super().__init__()
        if decoder_residual not in DECODER_RESIDUALS:
            raise ValueError(f"decoder_residual={decoder_residual!r}; choose one of {list(DECODER_RESIDUALS)}")
        self.decoder_residual = decoder_residual
        self.attention = SharedMultiheadAttention(dim, num_heads, attn_dropout)
        self.ffn = FeedForward(dim, ffn_dim, dropout)
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.norm3 = nn.LayerNorm(dim)
        self.drop1 = nn.Dropout(dropout)
        self.drop2 = nn.Dropout(dropout)
        self.drop3 = nn.Dropout(dropout)
        self.position = LearnedPosition2D(dim, pos_table_size)

    def template_kv(self, template: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Template features [B,C,h,w] -> projected (K, V) heads; template-only, so cached per target."""
        b, c, h, w = template.shape
        tokens = template.permute(0, 2, 3, 1).reshape(b, h * w, c)
        return self.attention.project_kv(tokens + self.position(h, w), tokens)

    def forward(self, tokens: torch.Tensor, token_side: int, saliency_features: torch.Tensor,
                template_kv: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        """tokens [B,N,C] (N = token_side**2), F_l [B,C,H,W] -> refined tokens [B,N,C]."""
        b, c, h, w = saliency_features.shape
        memory = saliency_features.permute(0, 2, 3, 1).reshape(b, h * w, c)
        pos_tokens = self.position(token_side, token_side, tokens.dtype)
        pos_memory = self.position(h, w, memory.dtype)
        a = self.attention(tokens + pos_tokens, memory + pos_memory, memory)
        t1 = self.norm1(tokens + self.drop1(a))
        b2 = self.attention.attend(self.attention.project_q(t1), *template_kv)
        t = self.norm2((t1 if self.decoder_residual == "encoder" else tokens) + self.drop2(b2))
        return self.norm3(t + self.drop3(self.ffn(t)))

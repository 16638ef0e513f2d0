"""Attention pooling: a few learned queries read a variable-length token set into one fixed token.

OTTER compresses each camera's text-aware visual tokens f_vl, and the text tokens f_l, this way
(paper Sec. 3.2). The queries are narrow (64 for vision, 32 for text) while keys and values come from
the wide CLIP space (D = 768 for ViT-L/14), so k/v project D -> width and the layer norm sits on the
queries only; the parameter counts of the paper's Table 4 follow from exactly this layout.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """(B, L, W) -> (B, heads, L, W / heads)."""
    b, n, w = x.shape
    return x.view(b, n, heads, w // heads).transpose(1, 2)


class PoolingBlock(nn.Module):
    """Pre-LN cross-attention from the queries to the inputs, then a pre-LN MLP, both residual."""

    def __init__(self, width: int, kv_dim: int, heads: int, mlp_dim: int, dropout: float = 0.0):
        super().__init__()
        if width % heads:
            raise ValueError(f"pooling width {width} is not divisible by {heads} heads")
        self.heads = heads
        self.ln_q = nn.LayerNorm(width)
        self.q = nn.Linear(width, width)
        self.k = nn.Linear(kv_dim, width)
        self.v = nn.Linear(kv_dim, width)
        self.o = nn.Linear(width, width)
        self.ln_mlp = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, mlp_dim), nn.GELU(), nn.Linear(mlp_dim, width))
        self.dropout = dropout

    def forward(self, q: torch.Tensor, x: torch.Tensor, attn_mask: torch.Tensor | None) -> torch.Tensor:
        # q: (B, R, W) queries; x: (B, N, Dkv) inputs; attn_mask: (B, 1, 1, N) bool, True = attend
        b, r, w = q.shape
        qh = _split_heads(self.q(self.ln_q(q)), self.heads)  # (B, h, R, W/h)
        kh = _split_heads(self.k(x), self.heads)  # (B, h, N, W/h)
        vh = _split_heads(self.v(x), self.heads)  # (B, h, N, W/h)
        drop = self.dropout if self.training else 0.0
        att = F.scaled_dot_product_attention(qh, kh, vh, attn_mask=attn_mask, dropout_p=drop)
        q = q + self.o(att.transpose(1, 2).reshape(b, r, w))  # (B, R, W)
        return q + self.mlp(self.ln_mlp(q))


class AttentionPooling(nn.Module):
    """``readouts`` learned queries of width ``width`` attend over (B, N, kv_dim) tokens; the outputs
    are concatenated into one (B, readouts * width) token."""

    def __init__(
        self,
        kv_dim: int,
        width: int,
        readouts: int,
        heads: int,
        blocks: int,
        mlp_dim: int,
        dropout: float = 0.0,
    ):
        super().__init__()
        self.queries = nn.Parameter(torch.randn(readouts, width) * width**-0.5)
        self.blocks = nn.ModuleList(
            PoolingBlock(width, kv_dim, heads, mlp_dim, dropout) for _ in range(blocks)
        )
        self.ln_out = nn.LayerNorm(width)
        self.out_dim = readouts * width

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """x: (B, N, kv_dim); mask: (B, N) bool, True for tokens to read (a row with none is read whole,
        so that an all-padding input gives a finite token rather than NaN). Returns (B, readouts * width)."""
        b = x.shape[0]
        attn_mask = None
        if mask is not None:
            if mask.shape != x.shape[:2]:
                raise ValueError(
                    f"pooling mask {tuple(mask.shape)} does not match tokens {tuple(x.shape[:2])}"
                )
            mask = mask | ~mask.any(-1, keepdim=True)  # (B, N)
            attn_mask = mask[:, None, None, :]  # (B, 1, 1, N)
        q = self.queries.to(x.dtype).expand(b, -1, -1)  # (B, R, W)
        for blk in self.blocks:
            q = blk(q, x, attn_mask)
        return self.ln_out(q).reshape(b, self.out_dim)  # (B, R * W)

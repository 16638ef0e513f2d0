"""Text-aware visual feature extraction, the paper's Eq. 4, and the fusions its ablations swap in.

    f_vl = softmax_over_patches(f_l f_v^T / tau) (f_v + PE)

f_l (B, K, D) and f_v (B, N, D) are L2-normalised CLIP features, so f_l f_v^T is a cosine similarity
and each of the K rows of f_vl is a convex combination of patch features (plus their positions): the
patches that look like that instruction token. tau is the only learnable quantity, parametrised as
CLIP's logit scale (log 1/tau) and clamped like CLIP's to [0, ln 100], so 1/tau lies in [1, 100] and
tau can never reach 0.
"""

from __future__ import annotations

import math

import torch
from torch import nn

MAX_LOGIT_SCALE = math.log(100.0)


def _sincos_1d(width: int, pos: torch.Tensor, base: float = 10000.0) -> torch.Tensor:
    """(M,) positions -> (M, width): half sines, half cosines of geometric frequencies from 1 to
    1/base radians per patch."""
    if width % 2:
        raise ValueError(f"sin-cos embedding needs an even width, got {width}")
    omega = 1.0 / base ** (torch.arange(width // 2, dtype=torch.float64) / (width / 2))  # (width/2,)
    angles = pos.double()[:, None] * omega[None]  # (M, width/2)
    return torch.cat([angles.sin(), angles.cos()], dim=1)


def sincos_pos_embed(dim: int, grid: tuple[int, int], kind: str = "2d", base: float = 10000.0,
                     scale: float = 1.0) -> torch.Tensor:
    """(h*w, dim) fixed patch position embedding, row-major like ViT's patch order.

    "2d": the ViT/MAE 2-D table, half the channels for the row, half for the column;
    "1d": one sin-cos table over the flattened patch index. ``base`` sets the slowest frequency
    (1/base rad per patch; MAE's 10000 was chosen for long sequences, a 12x12 grid only needs
    wavelengths of a few grid widths); ``scale`` multiplies the table (its rows have norm
    sqrt(dim/2) against the unit-norm patch features they are added to)."""
    if base <= 1.0:
        raise ValueError(f"pos_base={base} must be > 1 (the slowest frequency is 1/base rad per patch)")
    if scale <= 0.0:
        raise ValueError(f"pos_scale={scale} must be > 0")
    h, w = grid
    if kind == "1d":
        return scale * _sincos_1d(dim, torch.arange(h * w), base).float()
    if kind != "2d":
        raise ValueError(f"pos_embed={kind!r}: use 2d or 1d")
    if dim % 4:
        raise ValueError(f"2-D sin-cos embedding needs a width divisible by 4, got {dim}")
    rows, cols = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")  # (h, w) each
    halves = [_sincos_1d(dim // 2, ax.flatten(), base) for ax in (rows, cols)]  # (h*w, dim/2) each
    emb = torch.cat(halves, dim=1)
    return scale * emb.float()  # (h*w, dim)


class TextAwareExtraction(nn.Module):
    """Eq. 4 for one camera: the only parameter is the log scale (log 1/tau)."""

    def __init__(self, dim: int, grid: tuple[int, int], tau_init: float = 0.07, pos_embed: str = "2d",
                 pos_base: float = 10000.0, pos_scale: float = 1.0):
        super().__init__()
        if not 1.0 / 100.0 <= tau_init <= 1.0:
            raise ValueError(f"tau_init={tau_init} must lie in [0.01, 1] (logit scale clamped to [1, 100])")
        self.logit_scale = nn.Parameter(torch.tensor(math.log(1.0 / tau_init)))
        pe = sincos_pos_embed(dim, grid, pos_embed, pos_base, pos_scale)
        self.register_buffer("pos_embed", pe, persistent=False)

    def scale(self) -> torch.Tensor:
        """1 / tau, clamped to [1, 100] like CLIP's logit scale."""
        return self.logit_scale.clamp(0.0, MAX_LOGIT_SCALE).exp()

    @property
    def tau(self) -> torch.Tensor:
        return 1.0 / self.scale()

    def attention(self, f_l: torch.Tensor, f_v: torch.Tensor) -> torch.Tensor:
        """(B, K, D), (B, N, D) -> (B, K, N) softmax over patches of the scaled cosine similarity."""
        logits = self.scale() * torch.einsum("bkd,bnd->bkn", f_l, f_v.to(f_l.dtype))  # (B, K, N)
        return logits.softmax(dim=-1)

    def forward(self, f_l: torch.Tensor, f_v: torch.Tensor) -> torch.Tensor:
        """f_l: (B, K, D) normalised text tokens; f_v: (B, N, D) normalised patches -> f_vl (B, K, D).

        Rows of padded text tokens are computed like any other; the poolers downstream mask them."""
        if f_v.shape[1] != self.pos_embed.shape[0] or f_v.shape[2] != self.pos_embed.shape[1]:
            raise ValueError(
                f"patch features {tuple(f_v.shape[1:])} do not match the grid/width of the position "
                f"embedding {tuple(self.pos_embed.shape)}"
            )
        attn = self.attention(f_l, f_v)  # (B, K, N)
        values = f_v.to(f_l.dtype) + self.pos_embed.to(f_l.dtype)  # (B, N, D)
        return attn @ values  # (B, K, D)


class CrossAttentionFusion(nn.Module):
    """The ``xattn`` ablation: learned multi-head cross-attention from text tokens to patches
    (queries f_l, keys and values f_v + PE, all projected), in place of the parameter-free Eq. 4."""

    def __init__(self, dim: int, grid: tuple[int, int], heads: int, pos_embed: str = "2d",
                 pos_base: float = 10000.0, pos_scale: float = 1.0):
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        pe = sincos_pos_embed(dim, grid, pos_embed, pos_base, pos_scale)
        self.register_buffer("pos_embed", pe, persistent=False)

    def forward(self, f_l: torch.Tensor, f_v: torch.Tensor) -> torch.Tensor:
        """(B, K, D), (B, N, D) -> (B, K, D)."""
        kv = f_v.to(f_l.dtype) + self.pos_embed.to(f_l.dtype)  # (B, N, D)
        return self.attn(f_l, kv, kv, need_weights=False)[0]

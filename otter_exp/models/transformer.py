"""The causal policy transformer over per-step tokens, with a KV cache for step-by-step inference.

Pre-LN GPT-style blocks (fused q/k/v, output projection, two layer norms, GELU MLP) and a final layer
norm; time enters once, as a fixed sinusoidal embedding of each step's position in the context window,
so the module has no parameters beyond the paper's count.

Positions are counted over *valid* steps: with a (B, L) validity mask, the first valid step is
position 0 whatever padding precedes it, and padded steps are never attended to. This makes a window
padded on either side compute exactly what the same steps compute unpadded, which is what lets the
incremental path (``step``) reproduce ``forward`` bit for bit up to float rounding.

Inference on CPU runs the linear layers through oneDNN with weights packed once (``PackedLinears``):
the window recompute of closed-loop control is a handful of tokens through ~10M parameters, where
the default GEMM path is about 1.5-1.9x slower than packed oneDNN on the project's 2-core machine.
The packs follow the weights (rebuilt when a parameter changes) and are never used with autograd on.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

KV = tuple[torch.Tensor, torch.Tensor]  # (B, heads, S, head_dim) keys and values


def _onednn_linear_available() -> bool:
    return torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_reorder_linear_weight")


class PackedLinears:
    """oneDNN-packed copies of linear weights for grad-free CPU inference (float32, or bfloat16 after
    ``OtterPolicy.set_inference_dtype``: ~1.4x faster again on a CPU with AVX512-BF16).

    ``linear(x, weight, bias, rows)`` equals ``F.linear(x, weight[rows], bias[rows])`` up to float
    rounding. A pack holds a reference to its parameter and is checked against the parameter's storage
    and version counter, so an optimizer step or ``load_state_dict`` makes the next call repack it.
    Copies and pickles start empty (packs are a cache, not state)."""

    enabled = _onednn_linear_available()

    def __init__(self):
        self._packs: dict[tuple, tuple] = {}

    def __deepcopy__(self, memo):
        return PackedLinears()

    def __getstate__(self):
        return {}

    def __setstate__(self, state):
        self._packs = {}

    def linear(
        self,
        x: torch.Tensor,
        weight: torch.Tensor,
        bias: torch.Tensor | None,
        rows: tuple[int, int] | None = None,
    ) -> torch.Tensor:
        w = weight if rows is None else weight[rows[0] : rows[1]]
        b = bias if bias is None or rows is None else bias[rows[0] : rows[1]]
        usable = (
            self.enabled
            and not torch.is_grad_enabled()
            and x.device.type == "cpu"
            and x.dtype == weight.dtype
            and weight.dtype in (torch.float32, torch.bfloat16)
        )
        if not usable:
            return F.linear(x, w, b)
        key = (id(weight), rows)
        stamp = (weight.data_ptr(), weight._version)
        entry = self._packs.get(key)
        if entry is None or entry[0] is not weight or entry[1] != stamp:
            packed = torch.ops.mkldnn._reorder_linear_weight(w.detach().contiguous(), 16)
            entry = (weight, stamp, packed)
            self._packs[key] = entry
        return torch.ops.mkldnn._linear_pointwise(x.contiguous(), entry[2], b, "none", [], "")


def sinusoidal_embedding(length: int, width: int) -> torch.Tensor:
    """(length, width) fixed sin-cos table of Vaswani et al.; even channels sin, odd channels cos."""
    if width % 2:
        raise ValueError(f"sinusoidal embedding needs an even width, got {width}")
    pos = torch.arange(length, dtype=torch.float64)[:, None]  # (L, 1)
    freq = torch.exp(-math.log(10000.0) * torch.arange(0, width, 2, dtype=torch.float64) / width)  # (W/2,)
    table = torch.zeros(length, width, dtype=torch.float64)
    table[:, 0::2] = torch.sin(pos * freq)
    table[:, 1::2] = torch.cos(pos * freq)
    return table.float()


class CausalSelfAttention(nn.Module):
    def __init__(self, width: int, heads: int, dropout: float):
        super().__init__()
        if width % heads:
            raise ValueError(f"transformer width {width} is not divisible by {heads} heads")
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.o = nn.Linear(width, width)
        self.dropout = dropout
        self.packs = PackedLinears()  # shared with the block's MLP

    def project(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, L, W) -> q, k, v each (B, heads, L, W / heads)."""
        b, n, w = x.shape
        qkv = self.packs.linear(x, self.qkv.weight, self.qkv.bias)  # (B, L, 3W)
        qkv = qkv.view(b, n, 3, self.heads, w // self.heads)  # (B, L, 3, h, hd)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, h, L, hd)
        return q, k, v

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        # q: (B, h, L, hd); k, v: (B, h, S, hd); mask: (B, 1, L, S) bool, True = attend
        drop = self.dropout if self.training else 0.0
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=drop)  # (B, h, L, hd)
        b, h, n, hd = y.shape
        return self.packs.linear(
            y.transpose(1, 2).reshape(b, n, h * hd), self.o.weight, self.o.bias
        )  # (B, L, W)


class Block(nn.Module):
    def __init__(self, width: int, heads: int, mlp_dim: int, dropout: float):
        super().__init__()
        self.ln_1 = nn.LayerNorm(width)
        self.attn = CausalSelfAttention(width, heads, dropout)
        self.ln_2 = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, mlp_dim), nn.GELU(), nn.Linear(mlp_dim, width))
        self.drop = nn.Dropout(dropout)

    def feed_forward(self, x: torch.Tensor) -> torch.Tensor:
        """``self.mlp(self.ln_2(x))``, through the packed weights when they apply. (B, L, W) -> (B, L, W)."""
        fc, proj, packs = self.mlp[0], self.mlp[2], self.attn.packs
        h = self.mlp[1](packs.linear(self.ln_2(x), fc.weight, fc.bias))  # (B, L, mlp_dim)
        return packs.linear(h, proj.weight, proj.bias)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, KV]:
        # x: (B, L, W); mask: (B or 1, 1, L, L)
        q, k, v = self.attn.project(self.ln_1(x))
        x = x + self.drop(self.attn.attend(q, k, v, mask))
        x = x + self.drop(self.feed_forward(x))
        return x, (k, v)

    def forward_one(self, x: torch.Tensor, mask: torch.Tensor, idx: torch.Tensor) -> tuple[torch.Tensor, KV]:
        """The output at one position per row only (keys/values still for all). x: (B, L, W);
        mask: (B or 1, 1, L, L); idx: (B,) -> (B, 1, W), (k, v). A last layer needs no more than this."""
        b, n, w = x.shape
        heads = self.attn.heads
        rows = torch.arange(b, device=x.device)
        h = self.ln_1(x)
        weight, bias, packs = self.attn.qkv.weight, self.attn.qkv.bias, self.attn.packs
        kv = packs.linear(h, weight, bias, (w, 3 * w)).view(b, n, 2, heads, w // heads)  # (B, L, 2, h, hd)
        k, v = kv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, h, L, hd)
        q = packs.linear(h[rows, idx], weight, bias, (0, w)).view(b, heads, 1, w // heads)  # (B, h, 1, hd)
        m = mask[:, 0].expand(b, n, n)[rows, idx][:, None, None, :]  # (B, 1, 1, L)
        y = x[rows, idx][:, None] + self.drop(self.attn.attend(q, k, v, m))  # (B, 1, W)
        return y + self.drop(self.feed_forward(y)), (k, v)

    def step(self, x: torch.Tensor, pos: torch.Tensor, cache: KV) -> torch.Tensor:
        """One new token per row. x: (B, 1, W); pos: (B,) slot to write; cache k, v: (B, h, S, hd),
        updated in place. Slots after ``pos`` are masked, so stale entries there are harmless."""
        q, k, v = self.attn.project(self.ln_1(x))  # (B, h, 1, hd)
        ck, cv = cache
        rows = torch.arange(x.shape[0], device=x.device)
        ck[rows, :, pos] = k[:, :, 0]
        cv[rows, :, pos] = v[:, :, 0]
        slots = torch.arange(ck.shape[2], device=x.device)  # (S,)
        mask = (slots[None, :] <= pos[:, None])[:, None, None, :]  # (B, 1, 1, S)
        x = x + self.drop(self.attn.attend(q, ck, cv, mask))
        return x + self.drop(self.feed_forward(x))


class CausalTransformer(nn.Module):
    """Causal transformer over at most ``context`` steps of width ``width``."""

    def __init__(self, width: int, layers: int, heads: int, mlp_dim: int, context: int, dropout: float = 0.0):
        super().__init__()
        self.context = context
        self.heads = heads
        self.blocks = nn.ModuleList(Block(width, heads, mlp_dim, dropout) for _ in range(layers))
        self.ln_f = nn.LayerNorm(width)
        self.register_buffer("time_embed", sinusoidal_embedding(context, width), persistent=False)
        causal = torch.ones(context, context, dtype=torch.bool).tril()
        self.register_buffer("causal", causal, persistent=False)  # (T, T) the all-valid window's mask

    def forward(
        self, x: torch.Tensor, valid: torch.Tensor | None = None, only: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, list[KV]]:
        """x: (B, L, W) step tokens, L <= context; valid: (B, L) bool (None: all valid).

        Returns the outputs (B, L, W) and each layer's keys/values (B, h, L, hd) for a KV cache. With
        ``only`` (B,) position indices, returns just those rows' outputs (B, W), and the last layer
        skips the query, attention output and MLP of every other position (about 1/(2 x layers) of the
        work)."""
        b, n, _ = x.shape
        if n > self.context:
            raise ValueError(f"{n} steps exceed the transformer's context of {self.context}")
        low = self._low_precision()
        x = x.to(low) if low else x
        if valid is None:  # every step valid: positions 0..L-1, the causal mask, shared by all rows
            x = x + self.time_embed[:n].to(x.dtype)
            mask = self.causal[None, None, :n, :n]  # (1, 1, L, L)
        else:
            pos = (valid.long().cumsum(1) - 1).clamp(min=0)  # (B, L) position among valid steps
            x = x + self.time_embed[pos].to(x.dtype)
            causal = torch.ones(n, n, dtype=torch.bool, device=x.device).tril()  # (L, L)
            eye = torch.eye(n, dtype=torch.bool, device=x.device)
            # a padded query attends to itself only, so that no softmax row is empty
            mask = (causal[None] & valid[:, None, :]) | eye[None]  # (B, L, L)
            mask = mask[:, None]  # (B, 1, L, L)
        caches = []
        last = len(self.blocks) - 1
        for i, blk in enumerate(self.blocks):
            if only is not None and i == last:
                x, kv = blk.forward_one(x, mask, only)
                x = x[:, 0]  # (B, W)
            else:
                x, kv = blk(x, mask)
            caches.append(kv)
        out = self.ln_f(x)
        return (out.float() if low else out), caches

    def _low_precision(self) -> torch.dtype | None:
        """The weights' dtype when it is not float32 (an inference copy, ``set_inference_dtype``):
        tokens are cast to it on the way in and outputs back to float32 on the way out, so that the
        rest of the policy (pooling, the head, the ensembler's absolute poses) stays float32."""
        dtype = self.ln_f.weight.dtype
        return None if dtype == torch.float32 else dtype

    def empty_cache(self, batch: int, like: torch.Tensor) -> list[KV]:
        """Zeroed per-layer caches of ``context`` slots, dtype and device of ``like``."""
        width = self.ln_f.normalized_shape[0]
        shape = (batch, self.heads, self.context, width // self.heads)
        dtype = self._low_precision() or like.dtype
        return [(like.new_zeros(shape, dtype=dtype), like.new_zeros(shape, dtype=dtype)) for _ in self.blocks]

    def step(self, x: torch.Tensor, pos: torch.Tensor, caches: list[KV]) -> torch.Tensor:
        """Incremental forward of one token per row. x: (B, W); pos: (B,) its position (< context);
        caches: per-layer (k, v) holding positions 0..pos-1, updated in place. Returns (B, W)."""
        if int(pos.max()) >= self.context:
            raise ValueError(f"position {int(pos.max())} is outside the context of {self.context}")
        low = self._low_precision()
        x = x.to(low) if low else x
        h = (x + self.time_embed[pos].to(x.dtype))[:, None]  # (B, 1, W)
        for blk, cache in zip(self.blocks, caches):
            h = blk.step(h, pos, cache)
        out = self.ln_f(h[:, 0])  # (B, W)
        return out.float() if low else out

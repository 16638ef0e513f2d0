"""The causal policy transformer over per-step tokens, with a KV cache for step-by-step inference.

Pre-LN GPT-style blocks (fused q/k/v, output projection, two layer norms, GELU MLP) and a final layer
norm. Time enters in one of two parameter-free ways (``time_embed``, so the module has no parameters
beyond the paper's count):

- ``"absolute"``: a fixed sinusoidal embedding of each step's position in the context window, added to
  the tokens once. A window slide changes every step's position, so no KV cache survives it.
- ``"rope"`` (RoFormer's rotary embedding, the official PyTorch OTTER's choice): queries and keys of
  every layer are rotated by their step's position, so attention depends on relative positions only.
  A query attends to the last ``context`` steps (itself included): within a window of at most
  ``context`` steps that is the plain causal mask, and over a longer sequence (``forward`` accepts
  one) a sliding window. Keys cached with their absolute step then stay valid as the window slides,
  and ``step`` advances a ring buffer of ``context`` slots by one token: the closed loop's cost per step
  is that of one token, and it equals ``forward`` over the whole episode up to float rounding. Past
  the first slide this is not the window recompute that ``"absolute"`` does: the states of a
  window's older steps (layers 2 and up) were computed when those steps were newest, with the
  context they had then, so the deeper layers see up to ``layers x (context - 1)`` steps back.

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
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

KV = tuple[torch.Tensor, torch.Tensor]  # (B, heads, S, head_dim) keys and values
Rot = tuple[torch.Tensor, torch.Tensor] | None  # rotary C, S (..., L, head_dim) (``rotate``); None: absolute
ROPE_TABLE = 1024  # positions tabulated at first; the table doubles when an episode runs longer


class StepAt(NamedTuple):
    """Where a step's new token goes, shared by every layer: its cache slot (an int when all rows
    share it), the (B, 1, 1, S) mask of written slots, and its rotation (None: absolute time)."""

    slot: int | torch.Tensor
    mask: torch.Tensor
    rot: Rot


def _onednn_linear_available() -> bool:
    return torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_reorder_linear_weight")


def _onednn_bf16_linear_available() -> bool:
    """oneDNN packs bf16 weights only on CPUs with AVX512 (bw, vl, dq) or AVX-NE-CONVERT; on an AVX2-only
    CPU (e.g. AMD Zen 3) its reorder raises, so bf16 linears fall back to ``F.linear`` there."""
    probe = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    return _onednn_linear_available() and probe is not None and bool(probe())


class PackedLinears:
    """oneDNN-packed copies of linear weights for grad-free CPU inference (float32, or bfloat16 after
    ``OtterPolicy.set_inference_dtype``: ~1.4x faster again on a CPU with AVX512-BF16).

    ``linear(x, weight, bias, rows)`` equals ``F.linear(x, weight[rows], bias[rows])`` up to float
    rounding. A pack holds a reference to its parameter and is checked against the parameter's storage
    and version counter, so an optimizer step or ``load_state_dict`` makes the next call repack it.
    Copies and pickles start empty (packs are a cache, not state)."""

    enabled = _onednn_linear_available()
    bf16_enabled = _onednn_bf16_linear_available()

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
            and (weight.dtype == torch.float32 or (weight.dtype == torch.bfloat16 and self.bf16_enabled))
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


TIME_EMBEDS = ("absolute", "rope")


def rope_table(length: int, head_dim: int) -> torch.Tensor:
    """(length, 2 x head_dim) [cos, cos | -sin, sin] of RoFormer's angles pos * 10000^(-2i / head_dim)
    for positions 0..length-1 (the two halves of a head's channels are rotated as pairs), computed in
    float64 so that a rotation by a large absolute step is as exact as one by a small in-window one."""
    if head_dim % 2:
        raise ValueError(f"policy.time_embed=rope needs an even head width, got {head_dim}")
    freq = 10000.0 ** (-torch.arange(0, head_dim, 2, dtype=torch.float64) / head_dim)  # (hd/2,)
    ang = torch.arange(length, dtype=torch.float64)[:, None] * freq  # (L, hd/2)
    cos, sin = torch.cos(ang), torch.sin(ang)
    return torch.cat([cos, cos, -sin, sin], dim=-1).float()


def rotate(x: torch.Tensor, rot: tuple[torch.Tensor, torch.Tensor] | None) -> torch.Tensor:
    """x (..., hd) rotated pairwise (channel i with i + hd/2) by rot = ([cos, cos], [-sin, sin]), each
    broadcastable to x: x * C + swap_halves(x) * S, three kernels. rot None: x unchanged."""
    if rot is None:
        return x
    c, s = rot
    return torch.addcmul(x * c.to(x.dtype), torch.roll(x, x.shape[-1] // 2, dims=-1), s.to(x.dtype))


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

    def project(self, x: torch.Tensor, rot: Rot = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, L, W) -> q, k, v each (B, heads, L, W / heads); q and k rotated together by ``rot``."""
        b, n, w = x.shape
        qkv = self.packs.linear(x, self.qkv.weight, self.qkv.bias)  # (B, L, 3W)
        qkv = qkv.view(b, n, 3, self.heads, w // self.heads).permute(2, 0, 3, 1, 4)  # (3, B, h, L, hd)
        if rot is None:
            q, k, v = qkv.unbind(0)  # each (B, h, L, hd)
            return q, k, v
        q, k = rotate(qkv[:2], rot).unbind(0)
        return q, k, qkv[2]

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

    def forward(self, x: torch.Tensor, mask: torch.Tensor, rot: Rot = None) -> tuple[torch.Tensor, KV]:
        # x: (B, L, W); mask: (B or 1, 1, L, L); rot: C, S (B or 1, 1, L, hd) or None
        q, k, v = self.attn.project(self.ln_1(x), rot)
        x = x + self.drop(self.attn.attend(q, k, v, mask))
        x = x + self.drop(self.feed_forward(x))
        return x, (k, v)

    def forward_one(
        self, x: torch.Tensor, mask: torch.Tensor, idx: torch.Tensor, rot: Rot = None
    ) -> tuple[torch.Tensor, KV]:
        """The output at one position per row only (keys/values still for all). x: (B, L, W);
        mask: (B or 1, 1, L, L); idx: (B,); rot as in ``forward`` -> (B, 1, W), (k, v). A last layer
        needs no more than this."""
        b, n, w = x.shape
        heads = self.attn.heads
        rows = torch.arange(b, device=x.device)
        h = self.ln_1(x)
        weight, bias, packs = self.attn.qkv.weight, self.attn.qkv.bias, self.attn.packs
        kv = packs.linear(h, weight, bias, (w, 3 * w)).view(b, n, 2, heads, w // heads)  # (B, L, 2, h, hd)
        k, v = kv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, h, L, hd)
        q = packs.linear(h[rows, idx], weight, bias, (0, w)).view(b, heads, 1, w // heads)  # (B, h, 1, hd)
        if rot is not None:
            k = rotate(k, rot)
            q = rotate(q, tuple(r.expand(b, 1, n, r.shape[-1])[rows, :, idx][:, :, None] for r in rot))
        m = mask[:, 0].expand(b, n, n)[rows, idx][:, None, None, :]  # (B, 1, 1, L)
        y = x[rows, idx][:, None] + self.drop(self.attn.attend(q, k, v, m))  # (B, 1, W)
        return y + self.drop(self.feed_forward(y)), (k, v)

    def step(self, x: torch.Tensor, at: StepAt, cache: KV) -> torch.Tensor:
        """One new token per row. x: (B, 1, W); at: where it goes (``CausalTransformer.step``); cache
        k, v: (B, h, S, hd), updated in place. Slots not yet written in this episode are masked, so
        stale entries there are harmless."""
        q, k, v = self.attn.project(self.ln_1(x), at.rot)  # (B, h, 1, hd)
        ck, cv = cache
        if isinstance(at.slot, int):  # every row writes the same slot: a plain copy
            ck[:, :, at.slot] = k[:, :, 0]
            cv[:, :, at.slot] = v[:, :, 0]
        else:
            rows = torch.arange(x.shape[0], device=x.device)
            ck[rows, :, at.slot] = k[:, :, 0].to(ck.dtype)
            cv[rows, :, at.slot] = v[:, :, 0].to(cv.dtype)
        x = x + self.drop(self.attn.attend(q, ck, cv, at.mask))
        return x + self.drop(self.feed_forward(x))


class CausalTransformer(nn.Module):
    """Causal transformer over at most ``context`` steps of width ``width`` (``time_embed`` "rope": over
    any number, each step attending to the last ``context``; see the module docstring)."""

    def __init__(
        self,
        width: int,
        layers: int,
        heads: int,
        mlp_dim: int,
        context: int,
        dropout: float = 0.0,
        time_embed: str = "absolute",
    ):
        super().__init__()
        if time_embed not in TIME_EMBEDS:
            raise ValueError(f"policy.time_embed={time_embed!r}: use one of {', '.join(TIME_EMBEDS)}")
        self.context = context
        self.heads = heads
        self.time_embed_kind = time_embed
        self.blocks = nn.ModuleList(Block(width, heads, mlp_dim, dropout) for _ in range(layers))
        self.ln_f = nn.LayerNorm(width)
        if time_embed == "absolute":
            self.register_buffer("time_embed", sinusoidal_embedding(context, width), persistent=False)
        else:
            if width % heads or (width // heads) % 2:
                raise ValueError(f"policy.time_embed=rope needs an even head width, got {width}/{heads}")
            self.time_embed = None
            # a plain attribute, not a buffer: it stays float32 when the weights go to bf16 (and back)
            self.rope_table = rope_table(ROPE_TABLE, width // heads)
        causal = torch.ones(context, context, dtype=torch.bool).tril()
        self.register_buffer("causal", causal, persistent=False)  # (T, T) the all-valid window's mask

    @property
    def rope(self) -> bool:
        return self.time_embed_kind == "rope"

    def _rot(self, pos: torch.Tensor, longest: int | None = None) -> Rot:
        """pos (B or 1, L) -> rotary (C, S) (B or 1, 1, L, hd) (``rotate``), None for absolute time;
        ``longest``: an upper bound of pos when the caller knows one (saves a sync)."""
        if not self.rope:
            return None
        longest = int(pos.max()) + 1 if longest is None else longest
        table = self.rope_table
        if longest > table.shape[0]:
            table = rope_table(max(longest, 2 * table.shape[0]), table.shape[1] // 2)
        if table.device != pos.device:
            table = table.to(pos.device)
        self.rope_table = table
        c, s = table[pos].chunk(2, dim=-1)  # each (B, L, hd)
        return c[:, None], s[:, None]

    def forward(
        self, x: torch.Tensor, valid: torch.Tensor | None = None, only: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, list[KV]]:
        """x: (B, L, W) step tokens, L <= context (any L with rope); valid: (B, L) bool (None: all valid).

        Returns the outputs (B, L, W) and each layer's keys/values (B, h, L, hd) for a KV cache (with
        rope, keys rotated by their position). With ``only`` (B,) position indices, returns just those
        rows' outputs (B, W), and the last layer skips the query, attention output and MLP of every
        other position (about 1/(2 x layers) of the work)."""
        b, n, _ = x.shape
        if n > self.context and not self.rope:
            raise ValueError(f"{n} steps exceed the transformer's context of {self.context}")
        low = self._low_precision()
        x = x.to(low) if low else x
        if valid is None and n <= self.context:  # positions 0..L-1, the causal mask, shared by all rows
            if not self.rope:
                x = x + self.time_embed[:n].to(x.dtype)
            rot = self._rot(torch.arange(n, device=x.device)[None], n)
            mask = self.causal[None, None, :n, :n]  # (1, 1, L, L)
        else:
            valid = torch.ones(b, n, dtype=torch.bool, device=x.device) if valid is None else valid
            pos = (valid.long().cumsum(1) - 1).clamp(min=0)  # (B, L) position among valid steps
            if not self.rope:
                x = x + self.time_embed[pos].to(x.dtype)
            rot = self._rot(pos, n)
            causal = torch.ones(n, n, dtype=torch.bool, device=x.device).tril()  # (L, L)
            eye = torch.eye(n, dtype=torch.bool, device=x.device)
            keep = causal[None] & valid[:, None, :]  # (B, L, L)
            if n > self.context:  # rope's sliding window: the last ``context`` valid steps
                keep = keep & ((pos[:, :, None] - pos[:, None, :]) < self.context)
            mask = (keep | eye[None])[:, None]  # (B, 1, L, L); a padded query attends to itself only
        caches = []
        last = len(self.blocks) - 1
        for i, blk in enumerate(self.blocks):
            if only is not None and i == last:
                x, kv = blk.forward_one(x, mask, only, rot)
                x = x[:, 0]  # (B, W)
            else:
                x, kv = blk(x, mask, rot)
            caches.append(kv)
        out = self.ln_f(x)
        return (out.float() if low else out), caches

    def _low_precision(self) -> torch.dtype | None:
        """The weights' dtype when it is not float32 (an inference copy, ``set_inference_dtype``):
        tokens are cast to it on the way in and outputs back to float32 on the way out, so that the
        rest of the policy (pooling, the head, the ensembler's absolute poses) stays float32."""
        dtype = self.ln_f.weight.dtype
        return None if dtype == torch.float32 else dtype

    def cache_shape(self, batch: int) -> tuple[int, ...]:
        """(B, layers, h, context, hd): every layer's keys (or values) of ``context`` slots."""
        width = self.ln_f.normalized_shape[0]
        return (batch, len(self.blocks), self.heads, self.context, width // self.heads)

    def cache_dtype(self, like: torch.Tensor) -> torch.dtype:
        return self._low_precision() or like.dtype

    def empty_cache(self, batch: int, like: torch.Tensor) -> list[KV]:
        """Zeroed per-layer caches of ``context`` slots, dtype and device of ``like``."""
        shape = self.cache_shape(batch)[:1] + self.cache_shape(batch)[2:]
        dtype = self.cache_dtype(like)
        return [(like.new_zeros(shape, dtype=dtype), like.new_zeros(shape, dtype=dtype)) for _ in self.blocks]

    def step(self, x: torch.Tensor, pos: torch.Tensor, caches: list[KV]) -> torch.Tensor:
        """Incremental forward of one token per row. x: (B, W); pos: (B,) its position (< context for
        absolute embeddings; with rope any step, the cache a ring buffer of the last ``context``);
        caches: per-layer (k, v) holding the earlier positions, updated in place. Returns (B, W)."""
        top = int(pos.max())
        if not self.rope and top >= self.context:
            raise ValueError(f"position {top} is outside the context of {self.context}")
        low = self._low_precision()
        x = x.to(low) if low else x
        if not self.rope:
            x = x + self.time_embed[pos].to(x.dtype)
        rot = self._rot(pos[:, None], top + 1)
        slots = torch.arange(self.context, device=x.device)  # (S,)
        mask = (slots[None, :] <= pos[:, None])[:, None, None, :]  # (B, 1, 1, S)
        slot = pos % self.context
        first = int(slot[0])
        if x.shape[0] > 1 and not bool((slot == first).all()):
            first = slot  # rows write different slots
        at = StepAt(first, mask, rot)
        h = x[:, None]  # (B, 1, W)
        for blk, cache in zip(self.blocks, caches):
            h = blk.step(h, at, cache)
        out = self.ln_f(h[:, 0])  # (B, W)
        return out.float() if low else out

"""Patch features of an ``open_clip.CLIP`` through one of three readouts of the last vision block.

Why three: OTTER uses the last block's attention output X_attn (after ClearCLIP); MaskCLIP uses its
value path X_value (out_proj(v), no q.k mixing); X_out is the block's full output. All three go
through ``ln_post`` and ``proj`` like the pooled image feature, so they live in the text space:

    attn:  ln_post(out_proj(softmax(q k^T) v)) @ proj
    value: ln_post(out_proj(v)) @ proj
    out:   ln_post(x + attn(ln_1 x) + mlp(...)) @ proj

Supports open_clip's default ResidualAttentionBlock (nn.MultiheadAttention, batch first).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

READOUTS = ("attn", "value", "out")


def _value_path(attn: torch.nn.MultiheadAttention, y: torch.Tensor) -> torch.Tensor:
    """out_proj(W_v y + b_v) per token. y (B, L, W) -> (B, L, W)."""
    w = attn.in_proj_weight[2 * attn.embed_dim :]  # (W, W)
    b = attn.in_proj_bias[2 * attn.embed_dim :] if attn.in_proj_bias is not None else None
    return attn.out_proj(F.linear(y, w, b))


def _up_to_last_block(clip, images: torch.Tensor, readout: str, caller: str):
    """The vision tower run up to its last block: (visual, x (B, 1 + N, W) the last block's input,
    the last block, y = its ln_1(x)), after checking the readout name and the tower's layout."""
    if readout not in READOUTS:
        raise ValueError(f"readout {readout!r} is not one of {', '.join(READOUTS)}")
    v = clip.visual
    if getattr(v.transformer, "batch_first", True) is not True:
        raise ValueError(f"{caller} expects a batch-first vision transformer")
    x = v._embeds(images)  # (B, 1 + N, W)
    blocks = v.transformer.resblocks
    for blk in blocks[:-1]:
        x = blk(x)
    last = blocks[-1]
    return v, x, last, last.ln_1(x)


def patch_features(
    clip, images: torch.Tensor, readout: str = "value", normalize: bool = True
) -> torch.Tensor:
    """images (B, 3, H, W), already normalised -> (B, N, D) patch features (N = grid cells)."""
    v, x, last, y = _up_to_last_block(clip, images, readout, "patch_features")
    if readout == "attn":
        feats = last.attn(y, y, y, need_weights=False)[0]
    elif readout == "value":
        feats = _value_path(last.attn, y)
    else:
        feats = last(x)
    feats = v.ln_post(feats[:, 1:])  # drop CLS -> (B, N, W)
    if v.proj is not None:
        feats = feats @ v.proj  # (B, N, D)
    return F.normalize(feats, dim=-1) if normalize else feats


def image_and_patches(clip, images: torch.Tensor, readout: str = "attn") -> tuple[torch.Tensor, torch.Tensor]:
    """One pass of the vision tower for both losses: (image embedding (B, D), patches (B, N, D)), both
    L2-normalised; the same values as ``encode_image(normalize=True)`` and ``patch_features``.

    Why: the dense objective trains the patch readout while the global loss trains the pooled
    embedding; sharing the pass costs one tower run instead of two."""
    v, x, last, y = _up_to_last_block(clip, images, readout, "image_and_patches")
    attn = last.ls_1(last.attn(y, y, y, need_weights=False)[0])  # X_attn (B, 1 + N, W)
    out = x + attn
    out = out + last.ls_2(last.mlp(last.ln_2(out)))  # X_out (B, 1 + N, W)
    pooled, _ = v._pool(out)  # (B, W)
    if readout == "attn":
        feats = attn
    elif readout == "value":
        feats = _value_path(last.attn, y)
    else:
        feats = out
    feats = v.ln_post(feats[:, 1:])  # (B, N, W)
    if v.proj is not None:
        pooled, feats = pooled @ v.proj, feats @ v.proj  # (B, D), (B, N, D)
    return F.normalize(pooled, dim=-1), F.normalize(feats, dim=-1)


def text_features(clip, tokens: torch.Tensor, normalize: bool = True) -> torch.Tensor:
    """Pooled (EOT) text features (B, D), open_clip's own encode_text."""
    return clip.encode_text(tokens, normalize=normalize)


def preprocess(images_uint8: torch.Tensor, clip) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float normalised with the model's image mean/std."""
    mean = torch.tensor(clip.visual.image_mean, dtype=torch.float32).view(1, 3, 1, 1)
    std = torch.tensor(clip.visual.image_std, dtype=torch.float32).view(1, 3, 1, 1)
    x = images_uint8.permute(0, 3, 1, 2).float().div_(255.0)
    return (x - mean) / std

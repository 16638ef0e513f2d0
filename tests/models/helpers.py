"""Small stand-ins for the big models: a tiny open_clip.CLIP and a word tokenizer for it."""

from __future__ import annotations

import open_clip
import torch

from otter_exp.config import AblationConfig, PolicyConfig
from otter_exp.models.encoders import Encoder

CONTEXT = 16
VOCAB = 64  # id 0 pad, 1..61 words, 62 SOT, 63 EOT (the largest, for CLIP's argmax pooling)


def tiny_clip(dim: int = 32, image: int = 32, patch: int = 8) -> open_clip.CLIP:
    torch.manual_seed(0)
    return open_clip.CLIP(
        embed_dim=dim,
        vision_cfg={"image_size": image, "patch_size": patch, "width": 64, "layers": 2, "head_width": 32},
        text_cfg={"context_length": CONTEXT, "vocab_size": VOCAB, "width": 64, "heads": 2, "layers": 2},
    )


def tokenize(texts: list[str]) -> torch.Tensor:
    """Hash each word into 1..61; SOT words EOT, zero padded, like open_clip's tokenizers."""
    out = torch.zeros(len(texts), CONTEXT, dtype=torch.long)
    for i, text in enumerate(texts):
        words = [1 + sum(map(ord, w)) % (VOCAB - 3) for w in text.lower().split()][: CONTEXT - 2]
        ids = [VOCAB - 2, *words, VOCAB - 1]
        out[i, : len(ids)] = torch.tensor(ids)
    return out


def tiny_encoder(**kw) -> Encoder:
    return Encoder(tiny_clip(), tokenize, name="tiny", text_tokens=6, **kw)


def small_policy_cfg(**kw) -> PolicyConfig:
    base = dict(
        name="test",
        n_layers=2,
        n_heads=2,
        mlp_dim=32,
        context=4,
        horizon=3,
        pool_heads=2,
        pool_mlp=16,
        vision_pool_width=8,
        text_pool_width=8,
        proprio_width=8,
        exec_horizon=2,
    )
    base.update(kw)
    return PolicyConfig(**base)


ABLATIONS = {
    "otter": AblationConfig(),
    "dfp": AblationConfig(name="dfp", fusion="dfp"),
    "dfp_cls": AblationConfig(name="dfp_cls", fusion="dfp_cls"),
    "xattn": AblationConfig(name="xattn", fusion="xattn"),
    "no_fe": AblationConfig(name="no_fe", use_fe=False),
    "no_fl": AblationConfig(name="no_fl", use_fl=False),
    "no_clip_vision": AblationConfig(name="no_clip_vision", vision="scratch_vit"),
    "finetune_clip": AblationConfig(name="finetune_clip", finetune_encoder=True),
}

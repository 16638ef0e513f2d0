"""Frozen (or trainable) CLIP encoders behind one interface, for any ``open_clip.CLIP``.

The features OTTER needs are not what ``CLIP.encode_image`` returns, so the towers are run block by
block here, with no forward hooks and no hidden state:

- f_v (``encode_image(...)["patches"]``, (B, N, D)): the last vision block's feature chosen by
  ``readout`` — "attn" X_attn = attn(ln_1(x)), before the residual and the MLP (ClearCLIP, the paper);
  "value" the value projection -> out_proj with no q.k mixing (MaskCLIP); "out" the block output —
  then CLS dropped, ``ln_post``, ``proj``, L2-normalised. ``["cls"]`` (B, D) is CLIP's own normalised
  image embedding (the dfp_cls ablation).
- f_l (``encode_text``): per-token transformer output -> ``ln_final`` -> ``text_projection``,
  L2-normalised, the first K tokens, with a (B, K) mask True up to and including EOT. With CLIP's causal
  mask the first K outputs depend only on the first K tokens, so only those are run.

``build_encoder(enc_cfg, ablation_cfg)`` makes one from config: ``kind=open_clip`` (a tag, default
"openai", a local checkpoint file in open_clip or OpenAI format, an offline ``cache_dir``, or "none";
OpenAI's weights get QuickGELU, see ``load_open_clip``),
``kind=embedded`` (``otter_exp.models.embedded.load_embedded``), and ``kind=scratch_vit`` or
``ablation.vision=scratch_vit``: a ViT-Ti/16-style vision tower with half its layers, trained from
scratch, next to the frozen CLIP text tower.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import open_clip
import torch
import torch.nn.functional as F
from open_clip.transformer import QuickGELU, ResidualAttentionBlock, VisionTransformer
from torch import nn

from otter_exp.config import cfg_get
from otter_exp.models.clip_weights import load_open_clip
from otter_exp.runtime.integrity import hasher

READOUTS = ("attn", "value", "out")
OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)
OPENAI_STD = (0.26862954, 0.26130258, 0.27577711)

# ViT-Ti/16 (width 192, 3 heads, MLP 768) with half of its 12 layers: the paper's no_clip_vision tower
# beside a real CLIP (beside an embedded stand-in: scratch_vit_dims).
SCRATCH_VIT = {"width": 192, "heads": 3, "layers": 6, "mlp_ratio": 4.0, "patch_at_224": 16}


def _check_tower(visual: nn.Module) -> None:
    """The explicit forward below supports open_clip's plain ViT towers; say so clearly otherwise."""
    if not isinstance(visual, VisionTransformer):
        raise TypeError(
            f"OTTER needs an open_clip VisionTransformer image tower, got {type(visual).__name__}"
        )
    if visual.attn_pool is not None or visual.pool_type != "tok" or visual.final_ln_after_pool:
        raise TypeError("OTTER's features need a CLS-token ViT without attentional pooling")
    for blk in visual.transformer.resblocks:
        if type(blk) is not ResidualAttentionBlock or not isinstance(blk.attn, nn.MultiheadAttention):
            raise TypeError("OTTER's readouts need open_clip's default ResidualAttentionBlock")


def _value_readout(attn: nn.MultiheadAttention, x: torch.Tensor) -> torch.Tensor:
    """MaskCLIP: the value path of the attention alone, out_proj(v), each token kept to itself."""
    w = attn.embed_dim
    v = F.linear(x, attn.in_proj_weight[2 * w :], attn.in_proj_bias[2 * w :])  # (B, L, C)
    return attn.out_proj(v)


def _self_attention(attn: nn.MultiheadAttention, h: torch.Tensor) -> torch.Tensor:
    """``attn(h, h, h, need_weights=False)[0]`` for batch-first h (B, L, C), computed directly.

    Why: ``nn.MultiheadAttention.forward`` spends more time in Python checks than in arithmetic on
    small towers (the embedded encoder at batch 1); the math here is the same in-projection, SDPA and
    out-projection. Needs a plain MHA (shared q/k/v width, no bias_k/v, no zero attention)."""
    b, n, c = h.shape
    heads = attn.num_heads
    qkv = F.linear(h, attn.in_proj_weight, attn.in_proj_bias).view(b, n, 3, heads, c // heads)
    q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, heads, L, C / heads)
    drop = attn.dropout if attn.training else 0.0
    y = F.scaled_dot_product_attention(q, k, v, dropout_p=drop)  # (B, heads, L, C / heads)
    return attn.out_proj(y.transpose(1, 2).reshape(b, n, c))  # (B, L, C)


def _plain_mha(attn: nn.Module) -> bool:
    return (
        isinstance(attn, nn.MultiheadAttention)
        and attn._qkv_same_embed_dim
        and attn.in_proj_bias is not None
        and attn.bias_k is None
        and not attn.add_zero_attn
    )


def _block(blk: ResidualAttentionBlock, x: torch.Tensor) -> torch.Tensor:
    """One open_clip block on batch-first x (B, L, C), as ``blk(x)`` computes it."""
    x = x + blk.ls_1(_self_attention(blk.attn, blk.ln_1(x)))
    return x + blk.ls_2(blk.mlp(blk.ln_2(x)))


def vision_features(
    visual: VisionTransformer,
    images: torch.Tensor,
    readout: str,
    keys: tuple[str, ...] = ("patches", "cls"),
) -> dict[str, torch.Tensor]:
    """images: (B, 3, S, S) preprocessed -> {"patches": (B, N, D), "cls": (B, D)}, both L2-normalised.

    ``keys`` names the outputs wanted; only the work they need is done, and what is returned is
    identical (bit for bit) to the same entries of the full call. With the "value" readout and
    ``keys=("patches",)`` (the closed loop's call) the last block's attention mixing and MLP are
    skipped; with "attn", the last block's MLP; the CLS head runs only for "cls"."""
    if readout not in READOUTS:
        raise ValueError(f"readout={readout!r}: use one of {', '.join(READOUTS)}")
    unknown = set(keys) - {"patches", "cls"}
    if unknown or not keys:
        raise ValueError(f"keys={keys!r}: use 'patches' and/or 'cls'")
    dtype = next(visual.conv1.parameters()).dtype  # a linear patch embedding or a ConvStem
    x = visual.conv1(images.to(dtype))  # (B, C, h, w)
    x = x.flatten(2).transpose(1, 2)  # (B, N, C)
    cls = visual.class_embedding.to(x.dtype).expand(x.shape[0], 1, -1)  # (B, 1, C)
    x = torch.cat([cls, x], dim=1) + visual.positional_embedding.to(x.dtype)  # (B, 1+N, C)
    x = visual.ln_pre(x)
    blocks = visual.transformer.resblocks
    batch_first = visual.transformer.batch_first
    last = blocks[-1]
    need_out = "cls" in keys or ("patches" in keys and readout == "out")  # X_out of the last block
    need_attn = need_out or ("patches" in keys and readout == "attn")  # X_attn of the last block
    lean = all(_plain_mha(blk.attn) for blk in blocks)  # batch-first throughout
    if lean:
        for blk in blocks[:-1]:
            x = _block(blk, x)
    else:
        x = x if batch_first else x.transpose(0, 1)
        for blk in blocks[:-1]:
            x = blk(x)
        x = x if batch_first else x.transpose(0, 1)  # (B, 1+N, C)
    h = last.ln_1(x)
    attn = out = None
    if need_attn:
        if lean:
            attn = _self_attention(last.attn, h)
        elif batch_first:
            attn = last.attn(h, h, h, need_weights=False)[0]
        else:
            attn = last.attn(*(h.transpose(0, 1),) * 3, need_weights=False)[0].transpose(0, 1)
        attn = last.ls_1(attn)  # X_attn (B, 1+N, C)
    if need_out:
        out = x + attn
        out = out + last.ls_2(last.mlp(last.ln_2(out)))  # X_out (B, 1+N, C)
    result = {}
    if "patches" in keys:
        if readout == "attn":
            feat = attn[:, 1:]
        elif readout == "value":  # the same ops as the full call, so the same bits
            feat = last.ls_1(_value_readout(last.attn, h))[:, 1:]
        else:
            feat = out[:, 1:]
        patches = visual.ln_post(feat) @ visual.proj  # (B, N, D)
        result["patches"] = F.normalize(patches, dim=-1)
    if "cls" in keys:
        cls_emb = visual.ln_post(out[:, 0]) @ visual.proj  # (B, D), as CLIP.encode_image
        result["cls"] = F.normalize(cls_emb, dim=-1)
    return result


def _text_eot(clip: open_clip.CLIP, tokens: torch.Tensor) -> torch.Tensor:
    """(B, L) token ids -> (B,) index of the end-of-text token, as open_clip's text pooling finds it."""
    if getattr(clip, "text_pool_type", "argmax") == "eos" and getattr(clip, "text_eos_id", None) is not None:
        return (tokens == clip.text_eos_id).int().argmax(-1)
    return tokens.argmax(-1)


def text_features(clip: open_clip.CLIP, tokens: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """tokens: (B, L) -> (f_l (B, K, D) L2-normalised per token, mask (B, K) True up to EOT)."""
    if clip.attn_mask is None:
        raise TypeError("per-token text features need CLIP's causal text mask")
    k = min(k, tokens.shape[1])
    eot = _text_eot(clip, tokens)  # (B,)
    tokens = tokens[:, :k]  # causal: the first K outputs see only the first K tokens
    cast = clip.transformer.get_cast_dtype()
    x = clip.token_embedding(tokens).to(cast) + clip.positional_embedding[:k].to(cast)  # (B, K, C)
    mask = clip.attn_mask[:k, :k]
    if clip.transformer.batch_first:
        x = clip.transformer(x, attn_mask=mask)
    else:
        x = clip.transformer(x.transpose(0, 1), attn_mask=mask).transpose(0, 1)
    x = clip.ln_final(x)
    proj = clip.text_projection
    x = proj(x) if isinstance(proj, nn.Linear) else x @ proj  # (B, K, D)
    real = torch.arange(k, device=tokens.device)[None] <= eot[:, None]  # (B, K)
    return F.normalize(x, dim=-1), real


def _scratch_patch(image_size: int) -> int:
    """Patch 16 at 224 px, scaled with the image: the divisor of image_size nearest 16 * S / 224."""
    want = SCRATCH_VIT["patch_at_224"] * image_size / 224
    divisors = [p for p in range(1, image_size + 1) if image_size % p == 0]
    return min(divisors, key=lambda p: (abs(p - want), -p))


def scratch_vit_dims(image_size: int, stand_in: dict | None = None) -> dict:
    """The no_clip_vision tower's patch, width, heads, layers and MLP ratio.

    The paper replaces its ViT-L/14 CLIP with ViT-Ti/16 at half its layers: a *smaller* tower. Beside a
    real CLIP (open_clip) that is what is built, the patch scaled with the image. Beside an embedded
    stand-in (``stand_in``: its open_clip ``vision_cfg``), which is itself smaller than ViT-Ti, ViT-Ti/16
    would be the larger tower (at 96 px: 256 tokens, 6 layers of width 192, ~10x the step cost of
    finetuning the embedded small), so the tower keeps the paper's relation instead: the stand-in's own
    patch, width and heads with half its layers, on the same patch grid as the frozen rows."""
    if stand_in is None:
        return {
            "patch_size": _scratch_patch(image_size),
            **{k: SCRATCH_VIT[k] for k in ("width", "heads", "layers", "mlp_ratio")},
        }
    width = int(stand_in["width"])
    return {
        "patch_size": int(stand_in["patch_size"]),
        "width": width,
        "heads": max(1, width // int(stand_in.get("head_width", 64))),
        "layers": max(1, int(stand_in["layers"]) // 2),
        "mlp_ratio": float(stand_in.get("mlp_ratio", 4.0)),
    }


def uses_scratch_vit(enc_cfg: Any, ablation_cfg: Any = None) -> bool:
    """Whether the image tower is the no_clip_vision one (``encoder.kind`` or ``ablation.vision``)."""
    return (
        cfg_get(enc_cfg, "kind", "open_clip") == "scratch_vit"
        or cfg_get(ablation_cfg, "vision", "clip") == "scratch_vit"
    )


def embedded_vision_cfg(enc_cfg: Any) -> dict | None:
    """The open_clip ``vision_cfg`` of an embedded encoder config (None for other kinds)."""
    if cfg_get(enc_cfg, "kind", "open_clip") != "embedded":
        return None
    from otter_exp.models.embedded import register_model_configs

    register_model_configs()
    cfg = open_clip.get_model_config(cfg_get(enc_cfg, "model"))
    if cfg is None:
        raise ValueError(f"open_clip knows no model {cfg_get(enc_cfg, 'model')!r}")
    return dict(cfg["vision_cfg"])


def scratch_vision_tower(
    image_size: int, feature_dim: int, stand_in: dict | None = None
) -> VisionTransformer:
    """The no_clip_vision tower (``scratch_vit_dims``), randomly initialised, as an open_clip
    VisionTransformer so that the same explicit forward (and FLOP count) applies."""
    dims = scratch_vit_dims(image_size, stand_in)
    if image_size % dims["patch_size"]:
        raise ValueError(
            f"image_size={image_size} is not a multiple of the scratch ViT's patch {dims['patch_size']}"
        )
    return VisionTransformer(image_size=image_size, output_dim=feature_dim, **dims)


class Encoder(nn.Module):
    """One CLIP (image tower, or a scratch ViT in its place, and text tower) with OTTER's readouts.

    Attributes: ``name``, ``feature_dim`` D, ``grid`` (h, w), ``image_size`` S, ``text_tokens`` K,
    ``readout``, ``vision_trainable`` / ``text_trainable`` / ``trainable``, ``weights_id``."""

    def __init__(
        self,
        clip: open_clip.CLIP,
        tokenizer: Callable[[list[str]], torch.Tensor],
        name: str,
        readout: str = "attn",
        text_tokens: int = 15,
        finetune: bool = False,
        scratch_visual: VisionTransformer | None = None,
    ):
        super().__init__()
        if readout not in READOUTS:
            raise ValueError(f"readout={readout!r}: use one of {', '.join(READOUTS)}")
        visual = scratch_visual if scratch_visual is not None else clip.visual
        _check_tower(visual)
        pcfg = getattr(clip.visual, "preprocess_cfg", None) or {}
        self.clip = clip
        self.scratch_visual = scratch_visual
        if scratch_visual is not None:
            clip.visual = None  # the CLIP image tower is neither used nor stored
        self.tokenizer = tokenizer
        self.name = name
        self.readout = "out" if scratch_visual is not None else readout  # a fresh ViT has no ClearCLIP prior
        self.text_tokens = text_tokens
        self.feature_dim = int(visual.proj.shape[1])
        proj = clip.text_projection
        text_dim = proj.out_features if isinstance(proj, nn.Linear) else int(proj.shape[1])
        if text_dim != self.feature_dim:
            raise ValueError(f"image features are {self.feature_dim}-d but text features {text_dim}-d")
        self.grid = tuple(int(g) for g in visual.grid_size)
        self.image_size = int(visual.image_size[0])
        self.register_buffer(
            "mean", torch.tensor(pcfg.get("mean", OPENAI_MEAN)).view(1, 3, 1, 1), persistent=False
        )
        self.register_buffer(
            "std", torch.tensor(pcfg.get("std", OPENAI_STD)).view(1, 3, 1, 1), persistent=False
        )
        self.vision_trainable = finetune or scratch_visual is not None
        self.text_trainable = finetune
        for q in clip.parameters():
            q.requires_grad_(finetune)
        clip.logit_scale.requires_grad_(False)  # unused by OTTER's readouts
        if getattr(clip, "logit_bias", None) is not None:
            clip.logit_bias.requires_grad_(False)
        if scratch_visual is not None:
            scratch_visual.requires_grad_(True)
        if not self.trainable:
            self.eval()
        self._weights_id: str | None = None

    @property
    def trainable(self) -> bool:
        return self.vision_trainable or self.text_trainable

    @property
    def visual(self) -> VisionTransformer:
        return self.scratch_visual if self.scratch_visual is not None else self.clip.visual

    def train(self, mode: bool = True) -> Encoder:
        """Frozen towers stay in eval mode whatever the policy does."""
        super().train(mode)
        if not self.text_trainable:
            self.clip.eval()
        if self.vision_trainable and self.scratch_visual is None:
            self.clip.visual.train(mode)
        return self

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (B, H, W, 3), or float in [0, 1] as (B, H, W, 3) or (B, 3, H, W) -> (B, 3, S, S)
        normalised with the model's mean/std. Non-square frames are centre-cropped, then resized."""
        if images.dim() != 4:
            raise ValueError(f"images must be 4-D (B, H, W, 3) or (B, 3, H, W), got {tuple(images.shape)}")
        if images.dtype == torch.uint8:
            if images.shape[-1] != 3:
                raise ValueError(
                    f"uint8 images must be channels-last (B, H, W, 3), got {tuple(images.shape)}"
                )
            x = images.permute(0, 3, 1, 2).float() / 255.0
        elif images.shape[-1] == 3 and images.shape[1] != 3:
            x = images.permute(0, 3, 1, 2).float()
        elif images.shape[1] == 3:
            x = images.float()
        else:
            raise ValueError(f"images need 3 channels, got {tuple(images.shape)}")
        x = x.to(self.mean.device)
        h, w = x.shape[-2:]
        if h != w:
            s = min(h, w)
            top, left = (h - s) // 2, (w - s) // 2
            x = x[..., top : top + s, left : left + s]
        if x.shape[-1] != self.image_size:
            x = F.interpolate(
                x,
                size=(self.image_size, self.image_size),
                mode="bilinear",
                antialias=True,
                align_corners=False,
            )
        return (x - self.mean) / self.std  # (B, 3, S, S)

    def encode_image(
        self, images: torch.Tensor, keys: tuple[str, ...] = ("patches", "cls")
    ) -> dict[str, torch.Tensor]:
        """uint8 frames (B, H, W, 3) are preprocessed here; float (B, 3, S, S) input is taken as already
        preprocessed (e.g. augmented by the feature cache). -> {"patches": (B, N, D), "cls": (B, D)},
        or only the ``keys`` asked for (less work, the same values; see ``vision_features``)."""
        if images.dtype == torch.uint8 or images.shape[1] != 3 or images.shape[-1] != self.image_size:
            images = self.preprocess(images)
        return vision_features(self.visual, images, self.readout, keys)

    def tokenize(self, texts: list[str]) -> torch.Tensor:
        if isinstance(texts, str):
            texts = [texts]
        return self.tokenizer(list(texts)).to(self.clip.token_embedding.weight.device)

    def encode_text(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """B instructions -> (f_l (B, K, D), mask (B, K) bool)."""
        return text_features(self.clip, self.tokenize(texts), self.text_tokens)

    def flops_per_image(self) -> int:
        """FLOPs (2 per multiply-accumulate, open_clip's profile convention) of one image tower pass."""
        from otter_exp.models.flops import vision_tower_flops

        return vision_tower_flops(self.visual)

    @property
    def weights_id(self) -> str:
        """Stable hash of everything that determines the features: architecture, weights, readout, K
        and image size. A feature cache keyed by it is never reused across any of these. Computed once, at
        first use: for a trainable encoder it names the weights it started from."""
        if self._weights_id is None:
            h = hasher("sha256")
            h.update(
                f"{type(self.clip).__name__}|{self.readout}|{self.text_tokens}|{self.image_size}".encode()
            )
            if any(isinstance(m, QuickGELU) for m in self.clip.modules()):
                h.update(b"|quick_gelu")  # same weights, other features; GELU ids stay as they were
            for name, t in self.state_dict().items():
                t = t.detach().cpu().contiguous()
                h.update(f"{name}:{tuple(t.shape)}:{t.dtype}".encode())
                h.update(t.view(-1).view(torch.uint8).numpy().tobytes())
            self._weights_id = h.hexdigest()[:16]
        return self._weights_id


def encoder_is_trainable(ablation_cfg: Any) -> bool:
    """Whether the run trains its encoder (no_clip_vision's scratch ViT, finetune_clip): then batches
    carry pixels and no feature cache is built."""
    return cfg_get(ablation_cfg, "vision") == "scratch_vit" or bool(cfg_get(ablation_cfg, "finetune_encoder"))


def build_encoder(enc_cfg: Any, ablation_cfg: Any = None) -> Encoder:
    """EncoderConfig (+ AblationConfig) -> Encoder; see the module docstring for the kinds."""
    kind = cfg_get(enc_cfg, "kind", "open_clip")
    scratch = uses_scratch_vit(enc_cfg, ablation_cfg)
    finetune = bool(cfg_get(ablation_cfg, "finetune_encoder", False))
    if scratch and finetune:
        raise ValueError("no_clip_vision and finetune_clip are exclusive")
    if kind == "embedded":
        from otter_exp.models.embedded import load_embedded

        clip, tokenizer = load_embedded(enc_cfg)
    elif kind in ("open_clip", "scratch_vit"):
        model = cfg_get(enc_cfg, "model")
        clip = load_open_clip(model, cfg_get(enc_cfg, "pretrained", "openai"), cfg_get(enc_cfg, "cache_dir"))
        tokenizer = open_clip.get_tokenizer(model)
    else:
        raise ValueError(f"encoder.kind={kind!r}: use open_clip, embedded or scratch_vit")
    image_size = int(cfg_get(enc_cfg, "image_size", clip.visual.image_size[0]))
    scratch_visual = None
    if scratch:
        scratch_visual = scratch_vision_tower(
            image_size, int(clip.visual.proj.shape[1]), embedded_vision_cfg(enc_cfg)
        )
    elif image_size != clip.visual.image_size[0]:
        raise ValueError(
            f"encoder.image_size={image_size} but {cfg_get(enc_cfg, 'model')} takes "
            f"{clip.visual.image_size[0]} px"
        )
    enc = Encoder(
        clip,
        tokenizer,
        name=str(cfg_get(enc_cfg, "name", cfg_get(enc_cfg, "model"))) + ("+scratch_vit" if scratch else ""),
        readout=cfg_get(enc_cfg, "readout", "attn"),
        text_tokens=int(cfg_get(enc_cfg, "text_tokens", 15)),
        finetune=finetune,
        scratch_visual=scratch_visual,
    )
    want = cfg_get(enc_cfg, "feature_dim")
    if want is not None and int(want) != enc.feature_dim:
        raise ValueError(f"encoder.feature_dim={want} but the model gives {enc.feature_dim}-d features")
    return enc


def encoder_geometry(enc_cfg: Any, ablation_cfg: Any = None) -> tuple[int, tuple[int, int]]:
    """(feature_dim D, patch grid (h, w)) of an encoder config, read from open_clip's model config
    without building the model (the scratch ViT's grid for no_clip_vision)."""
    kind = cfg_get(enc_cfg, "kind", "open_clip")
    model = cfg_get(enc_cfg, "model")
    if kind == "embedded":
        from otter_exp.models.embedded import register_model_configs

        register_model_configs()
    cfg = open_clip.get_model_config(model)
    if cfg is None:
        raise ValueError(f"open_clip knows no model {model!r}")
    dim = int(cfg["embed_dim"])
    size = int(cfg_get(enc_cfg, "image_size", 0) or cfg["vision_cfg"].get("image_size", 224))
    if uses_scratch_vit(enc_cfg, ablation_cfg):
        g = size // scratch_vit_dims(size, cfg["vision_cfg"] if kind == "embedded" else None)["patch_size"]
        return dim, (g, g)
    patch = cfg["vision_cfg"]["patch_size"]
    native = cfg["vision_cfg"].get("image_size", 224)
    native = native if isinstance(native, int) else native[0]
    return dim, (native // patch, native // patch)

"""FLOPs of one image through an encoder's vision tower, attention included.

Convention: FLOPs = 2 x multiply-accumulates of the matrix products (patch embedding, q/k/v, q.k^T,
attention x v, output projection, MLP, final projection of the CLS token); layer norms, softmax and
activations are not counted. This is the convention of open_clip's published model profile (ViT-B-32
image tower 8.82 GFLOPs, ViT-B-16 35.1, ViT-L-14 162.0, i.e. 4.41 / 17.6 / 81.0 GMACs) and of
``torch.utils.flop_counter.FlopCounterMode``.

``image_gflops`` counts analytically from the tower's dimensions, so it needs no weights and is exact.
``measured_flops`` counts with ``FlopCounterMode`` for cross-checking: it must run with autograd
recording and the math SDPA kernel, because under ``no_grad`` ``nn.MultiheadAttention`` takes a fused
fast path whose attention the counter does not see (undercounting ViTs by about a third).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from otter_exp.config import cfg_get


def vit_macs(
    image_size: int,
    patch: int,
    width: int,
    layers: int,
    mlp_width: int,
    out_dim: int,
    stem_macs: int | None = None,
) -> int:
    """Multiply-accumulates of a CLS-token ViT forward (one image); ``stem_macs`` replaces the linear
    patch embedding's count for a conv stem."""
    n_patch = (image_size // patch) ** 2
    n = n_patch + 1  # with CLS
    embed = n_patch * width * 3 * patch * patch if stem_macs is None else stem_macs
    per_block = (
        n * width * 3 * width  # q, k, v
        + 2 * n * n * width  # q.k^T and attention x v, over all heads
        + n * width * width  # output projection
        + 2 * n * width * mlp_width  # MLP
    )
    return embed + layers * per_block + width * out_dim


def vision_tower_flops(visual: nn.Module) -> int:
    """FLOPs of an open_clip VisionTransformer instance at its own image size."""
    blocks = visual.transformer.resblocks
    mlp_width = blocks[0].mlp.c_fc.out_features
    image = int(visual.image_size[0])
    stem = visual.conv1
    if isinstance(stem, nn.Conv2d):
        width, _, patch, _ = stem.weight.shape
        stem_macs = None
    else:  # models.embedded.ConvStem
        width, patch, stem_macs = stem[-1].out_channels, stem.patch, stem.macs(image)
    return 2 * vit_macs(
        image, int(patch), int(width), len(blocks), int(mlp_width), int(visual.proj.shape[1]), stem_macs
    )


def _from_open_clip_config(model: str) -> int:
    import open_clip

    cfg = open_clip.get_model_config(model)
    if cfg is None:
        raise ValueError(f"open_clip has no model config {model!r}")
    v = cfg["vision_cfg"]
    if not isinstance(v.get("layers"), int) or "timm_model_name" in v:
        raise ValueError(f"{model}: only plain ViT image towers are counted")
    image = v.get("image_size", 224)
    image = image if isinstance(image, int) else image[0]
    width = v["width"]
    mlp = int(width * v.get("mlp_ratio", 4.0))
    from otter_exp.models.embedded import ConvStem, stem_spec

    spec = stem_spec(model)
    stem = None if spec is None else ConvStem(width, v["patch_size"], spec["channels"]).macs(image)
    return 2 * vit_macs(image, v["patch_size"], width, v["layers"], mlp, cfg["embed_dim"], stem)


def image_gflops(encoder_or_cfg: Any, ablation_cfg: Any = None) -> float:
    """GFLOPs per image for an ``Encoder``, a vision tower module, or an EncoderConfig (+ ablation):
    open_clip and embedded kinds from open_clip's model config (no weights), scratch_vit from
    ``encoders.scratch_vit_dims``."""
    if hasattr(encoder_or_cfg, "flops_per_image"):
        return encoder_or_cfg.flops_per_image() / 1e9
    if isinstance(encoder_or_cfg, nn.Module):
        return vision_tower_flops(encoder_or_cfg) / 1e9
    cfg = encoder_or_cfg
    kind = cfg_get(cfg, "kind", "open_clip")
    from otter_exp.models.encoders import embedded_vision_cfg, scratch_vision_tower, uses_scratch_vit

    if uses_scratch_vit(cfg, ablation_cfg):
        stand_in = embedded_vision_cfg(cfg)
        default_size = stand_in["image_size"] if stand_in else 224
        size, dim = (
            int(cfg_get(cfg, "image_size", None) or default_size),
            int(cfg_get(cfg, "feature_dim", 768)),
        )
        tower = scratch_vision_tower(size, dim, stand_in)
        return vision_tower_flops(tower) / 1e9
    if kind == "embedded":
        from otter_exp.models.embedded import register_model_configs

        register_model_configs()  # the otter-emb-* architectures become open_clip configs
    return _from_open_clip_config(cfg_get(cfg, "model")) / 1e9


def measured_flops(visual: nn.Module, batch: int = 1) -> int:
    """FlopCounterMode count of one forward of ``visual`` on ``batch`` random images, per image."""
    from torch.nn.attention import SDPBackend, sdpa_kernel
    from torch.utils.flop_counter import FlopCounterMode

    size = int(visual.image_size[0])
    x = torch.randn(batch, 3, size, size, device=next(visual.parameters()).device, requires_grad=True)
    counter = FlopCounterMode(display=False)
    with torch.enable_grad(), sdpa_kernel(SDPBackend.MATH), counter:
        visual(x)  # x requiring grad keeps nn.MultiheadAttention off its uncounted fast path
    return counter.get_total_flops() // batch

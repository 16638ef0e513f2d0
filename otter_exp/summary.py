"""``stage=summary``: the policy's trainable parameters by part, checkable against the paper's Table 4.

A frozen encoder contributes no trainable parameters, so it is not built (its feature width and grid
come from open_clip's model config); a trainable one (finetune_clip, no_clip_vision) is built with
random weights, since only its size matters here.
"""

from __future__ import annotations

import copy
from typing import Any

from omegaconf import OmegaConf

from otter_exp.factories import make_policy
from otter_exp.models.encoders import encoder_is_trainable
from otter_exp.models.flops import image_gflops

LABELS = {
    "transformer": "causal transformer",
    "action_head": "action head",
    "proprio": "proprio encoder (f_e)",
    "state_embedding": "state embedding (oracle_state)",
    "vision_pooling": "vision pooling (all cameras)",
    "text_pooling": "text pooling (f'_l)",
    "temperatures": "temperatures (one per camera)",
    "xattn_fusion": "cross-attention fusion (xattn)",
    "encoder": "encoder (trainable)",
}


def format_summary(cfg: Any) -> str:
    """The table of the run config ``cfg``."""
    cfg = copy.deepcopy(cfg)
    if encoder_is_trainable(cfg.ablation):
        if OmegaConf.is_config(cfg):
            OmegaConf.set_readonly(cfg, False)
        cfg.encoder.pretrained = "none"
    policy = make_policy(cfg, with_encoder=False)
    parts = policy.parameter_breakdown()
    total = sum(parts.values())
    try:
        gflops = f"{image_gflops(cfg.encoder, cfg.ablation):.2f} GFLOPs/image (2 x MACs)"
    except Exception as err:  # the count is informative only; never hide the table behind it
        gflops = f"GFLOPs unavailable: {err}"
    frozen = "trainable" if encoder_is_trainable(cfg.ablation) else "frozen"
    lines = [
        f"OTTER policy={cfg.policy.name} ablation={cfg.ablation.name} encoder={cfg.encoder.name} "
        f"({cfg.encoder.model}, {frozen}, {gflops})",
        f"features {policy.feature_dim}-d on a {policy.grid[0]}x{policy.grid[1]} grid; cameras "
        f"{','.join(policy.cameras)}; token width {policy.token_width}; context {policy.context}; "
        f"horizon {policy.horizon}",
        f"{'part':<34}{'parameters':>14}",
    ]
    lines += [f"{LABELS.get(k, k):<34}{v:>14,}" for k, v in parts.items()]
    lines += [f"{'total trainable':<34}{total:>14,}", f"trainable_params={total}"]
    return "\n".join(lines)

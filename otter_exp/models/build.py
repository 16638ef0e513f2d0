"""Build the policy (and the encoder it needs) from the composed app config."""

from __future__ import annotations

from typing import Any

from otter_exp.models.encoders import Encoder, build_encoder, encoder_geometry
from otter_exp.models.policy import OtterPolicy


def encoder_is_trainable(ablation_cfg: Any) -> bool:
    return ablation_cfg.vision == "scratch_vit" or bool(ablation_cfg.finetune_encoder)


def build_policy(cfg: Any, encoder: Encoder | None = None, with_encoder: bool = True,
                 state_dim: int = 0) -> OtterPolicy:
    """cfg: the app config (encoder, policy, ablation, data.cameras). ``with_encoder=False`` builds a
    policy that reads cached features only (no CLIP in memory); a trainable encoder is always built.
    ``state_dim``: the env's privileged-state width, which ablation.step_input=oracle_state needs
    (models never import envs: the caller passes ``envs.state.STATE_DIM``)."""
    if encoder is None and (with_encoder or encoder_is_trainable(cfg.ablation)):
        encoder = build_encoder(cfg.encoder, cfg.ablation)
    if encoder is not None:
        dim, grid = encoder.feature_dim, encoder.grid
    else:
        dim, grid = encoder_geometry(cfg.encoder, cfg.ablation)
    return OtterPolicy(cfg.policy, cfg.ablation, dim, list(cfg.data.cameras), grid=grid, encoder=encoder,
                       state_dim=state_dim)

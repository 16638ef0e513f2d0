"""Load a trained policy from a run directory, ready for ``reset(instructions)`` / ``act(obs)``.

This is the public inference entry: the run's own resolved config rebuilds the encoder and the policy,
and the final checkpoint (or the latest, with ``final_only=False``) supplies the trained weights.
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig

from otter_exp.appfiles import read_json
from otter_exp.config import load_run_config
from otter_exp.training.checkpoint import STATE, CheckpointError, latest_checkpoint, load_checkpoint
from otter_exp.training.device import resolve_device


def build_run_encoder(cfg: DictConfig, device: torch.device | str = "cpu"):
    """The run's encoder. Seeded, so that one with random weights (pretrained=none, the scratch ViT
    of no_clip_vision) is the same on every call: its feature cache and checkpoints keep matching."""
    from otter_exp.models.encoders import build_encoder

    torch.manual_seed(int(cfg.seed))
    return build_encoder(cfg.encoder, cfg.ablation).to(device)


def build_run_policy(cfg: DictConfig, encoder):
    """The run's policy with its initial weights (seeded: the same on every rank and every rerun)."""
    from otter_exp.envs.state import STATE_DIM
    from otter_exp.models.build import build_policy

    torch.manual_seed(int(cfg.seed))
    return build_policy(cfg, encoder=encoder, state_dim=STATE_DIM)


def load_policy(run_dir: str | Path, device: str = "auto", final_only: bool = True, precision: str = "fp32"):
    """-> (policy in eval mode on ``device``, the run's config, the checkpoint directory used).
    ``precision="bf16"`` runs its encoder and transformer in bfloat16 (``set_inference_dtype``)."""
    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    ckpt = latest_checkpoint(run_dir / "checkpoints")
    if ckpt is None:
        raise CheckpointError(f"{run_dir} has no checkpoint: train it first")
    if final_only and not read_json(ckpt / STATE, "the checkpoint cannot be used").get("final"):
        raise CheckpointError(f"{ckpt} is not the final checkpoint of {run_dir} (training did not finish); "
                              "pass final_only=False to use it anyway")
    dev = resolve_device(device)
    encoder = build_run_encoder(cfg, dev)
    policy = build_run_policy(cfg, encoder)
    load_checkpoint(ckpt, policy=policy)
    policy = policy.to(dev).eval()
    if precision != "fp32":
        policy.set_inference_dtype(precision)
    return policy, cfg, ckpt

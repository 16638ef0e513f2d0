"""Load a trained policy from a run directory, ready for ``reset(instructions)`` / ``act(obs)``.

This is the public inference entry: the run's own resolved config rebuilds the encoder and the policy,
and the final checkpoint (or the latest, with ``final_only=False``) supplies the trained weights.
"""

from __future__ import annotations

from pathlib import Path

from otter_exp.config import load_run_config
from otter_exp.factories import make_encoder, make_policy
from otter_exp.runtime.appfiles import read_json
from otter_exp.runtime.checkpoint import STATE, CheckpointError, latest_checkpoint, load_checkpoint
from otter_exp.runtime.device import resolve_device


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
    policy = make_policy(cfg, make_encoder(cfg, dev))
    load_checkpoint(ckpt, policy=policy)
    policy = policy.to(dev).eval()
    if precision != "fp32":
        policy.set_inference_dtype(precision)
    return policy, cfg, ckpt

"""Normalisation statistics of a dataset, set on a fresh policy before training.

Why chunks: the policy predicts H-step action chunks, each relative to the pose at its frame, so the
action statistics are those of these chunk targets, not of the one-step actions the dataset stores.
"""

from __future__ import annotations

import torch

from otter_exp.data.windows import WindowSampler, action_chunks


def chunk_stats(ds, horizon: int) -> dict:
    """{"action", "proprio"[, "state"]: {"mean", "std"}} of ``ds`` for a policy of ``horizon`` H."""
    eps = ds.episodes
    sampler = WindowSampler(eps["start"].to_numpy(), eps["length"].to_numpy(), 1, horizon)
    w = sampler.windows_at(torch.arange(sampler.num_frames))
    proprio, target = ds.td["proprio"].clone(), ds.td["target"].clone()
    chunks = action_chunks(proprio, target, w)[w.chunk_mask]  # (M, 10) valid targets only
    # Per-step proprio statistics are the dataset's own (stats.json, written with it).
    own = (getattr(ds, "stats", None) or {}).get("proprio")
    proprio_stats = ({"mean": list(own["mean"]), "std": list(own["std"])} if own else
                     {"mean": proprio.mean(0).tolist(), "std": proprio.std(0).tolist()})
    stats = {
        "action": {"mean": chunks.mean(0).tolist(), "std": chunks.std(0).tolist()},
        "proprio": proprio_stats,
    }
    if getattr(ds, "state_dim", 0):
        state = ds.td["state"].clone()  # (N, S)
        stats["state"] = {"mean": state.mean(0).tolist(), "std": state.std(0).tolist()}
    return stats

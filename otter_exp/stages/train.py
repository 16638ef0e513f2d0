"""The training stages: OTTER-Pre's pretraining on ``pretrain_data`` (when set) and training on the
run's data, each resumed from the latest checkpoint of its directory, recorded in products.json with
the hash of its final weights (what ``stage=eval`` compares before it evaluates them).
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from omegaconf import OmegaConf

from otter_exp.factories import make_batches
from otter_exp.runconfig import pretrain_data_config
from otter_exp.runtime import distributed as D
from otter_exp.runtime.checkpoint import (
    CKPT_DIR,
    has_checkpoint,
    latest_checkpoint,
    load_checkpoint,
    weights_digest,
)
from otter_exp.runtime.status import PipelineError, Products
from otter_exp.stages.data import stage_cache, stage_collect

log = logging.getLogger(__name__)


def init_from(policy, source: str) -> Path:
    """Load trainable weights from a checkpoint directory or a run directory's latest checkpoint."""
    src = Path(source)
    ckpt = latest_checkpoint(src / CKPT_DIR) if (src / CKPT_DIR).is_dir() else src
    if ckpt is None or not (ckpt / "state.json").is_file():
        raise PipelineError(f"train.init_from={source!r} holds no checkpoint")
    load_checkpoint(ckpt, policy=policy)
    return ckpt


def fit(cfg, train_cfg, policy, encoder, ds, cache, out_dir: Path, dist: D.DistInfo, device: torch.device,
        on_step=None, init=None):
    """One training run into ``out_dir`` (resumed if it has a checkpoint). On a fresh start the policy
    gets the data's normalisation stats, then ``init(policy)`` may load weights (finetuning)."""
    from otter_exp.data.stats import chunk_stats
    from otter_exp.training.trainer import train

    world = dist.world_size
    if train_cfg.batch_size % world:
        raise PipelineError(f"train.batch_size={train_cfg.batch_size} is not divisible by {world} processes")
    if not has_checkpoint(out_dir / CKPT_DIR):
        if init is not None:
            init(policy)
        policy.set_stats(chunk_stats(ds, int(cfg.policy.horizon)))  # this data's statistics
    source = make_batches(cfg, train_cfg, ds, cache, encoder, world)
    res = train(policy, source, train_cfg, out_dir, seed=int(cfg.seed), dist=dist, device=device,
                precision=cfg.precision, on_step=on_step)
    final = latest_checkpoint(out_dir / CKPT_DIR) if dist.is_main else None
    return res, final


def stage_pretrain(cfg, policy, encoder, run_dir: Path, products: Products, dist: D.DistInfo,
                   device: torch.device, on_step=None) -> Path | None:
    """OTTER-OXE analog: train on ``pretrain_data`` first (into run_dir/pretrain)."""
    if cfg.get("pretrain_data") is None:
        return None
    data = pretrain_data_config(cfg)
    ds = stage_collect(cfg, products, dist, data_cfg=data, name="pretrain_collect")
    cache = stage_cache(cfg, encoder, ds, products, dist, device, name="pretrain_cache")
    train_cfg = OmegaConf.merge(cfg.train, {"steps": cfg.train.pretrain_steps or cfg.train.steps,
                                            "init_from": None})
    res, final = fit(cfg, train_cfg, policy, encoder, ds, cache, run_dir / "pretrain", dist, device,
                     on_step=on_step)
    if dist.is_main:
        products.set("pretrain", {"checkpoint": str(final), "step": res.step,
                                  "weights": weights_digest(final), "final_metrics": res.metrics})
    return run_dir / "pretrain"


def stage_train(cfg, policy, encoder, ds, cache, run_dir: Path, products: Products, dist: D.DistInfo,
                device: torch.device, on_step=None, pretrained: Path | None = None):
    """Train on the run's data, initialised from the pretraining stage or ``train.init_from``."""
    sources = [str(pretrained)] if pretrained is not None else []
    if cfg.train.get("init_from"):
        sources.append(str(cfg.train.init_from))
    if len(sources) > 1:  # validate() refuses the config first
        raise PipelineError("pretrain_data and train.init_from both initialise the policy; use one")

    def init(p):
        log.info("train: initialised from %s", init_from(p, sources[0]))

    res, final = fit(cfg, cfg.train, policy, encoder, ds, cache, run_dir, dist, device, on_step=on_step,
                     init=init if sources else None)
    if dist.is_main:
        products.set("train", {"checkpoint": str(final), "step": res.step,
                               "weights": weights_digest(final), "final_metrics": res.metrics})
    return res

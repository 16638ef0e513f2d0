"""The experiment app's stages: collect -> cache -> train -> eval -> results (and ``summary``).

``run(cfg)`` takes the composed config (never Hydra's global state). ``cfg.stage`` names the last
stage to run: ``collect``, ``cache`` and ``train`` run every stage up to themselves; ``eval`` evaluates
the run's final checkpoint (it fails clearly if there is none); ``all`` does everything; ``summary``
logs the model summary and touches nothing.

Every stage reuses what exists when its key matches: the dataset (``data.collect`` keys it by the data
config), the feature cache (keyed by encoder weights, dataset hash and augmentation), training (the
latest checkpoint of the run directory, so a rerun resumes a killed run) and evaluation (the key of the
final weights and the eval config). The run directory's ``products.json`` records each product's key
and content hash; a rerun whose dataset or cache no longer has the recorded hash is refused instead of
continuing a run on other data. A run verifies the bytes of a dataset or cache in full when it first
adopts it and records cheap stamps (``integrity.verify_on_reuse``); ``stage=eval`` checks the final
weights against the hash recorded when training ended. Damage is an error naming the file and the fix.
Only rank 0 writes, and only rank 0 logs below WARNING. ``status.json`` tells analysis what state the
run is in (running, done, failed, preempted).

Inputs that replace a stage's own product: ``data.path`` (use this existing dataset directory; it must
match the config) and ``train.init_from`` (initialise the policy from a checkpoint directory or a run
directory's final checkpoint; its architecture must match). ``pretrain_data`` (a data option composed
by Hydra, ``data@pretrain_data=pretrain``) adds OTTER-Pre's pretraining stage before training.

This module is the wiring only: the stages live in ``otter_exp.stages``, the parts they build in
``otter_exp.factories``, and the run's bookkeeping in ``otter_exp.runtime``.
"""

from __future__ import annotations

import contextlib
import logging

from omegaconf import DictConfig

from otter_exp.config import validate
from otter_exp.factories import make_encoder, make_policy
from otter_exp.runconfig import check_oracle
from otter_exp.runtime import distributed as D
from otter_exp.runtime.cores import resolve_workers, torch_threads
from otter_exp.runtime.device import resolve_device
from otter_exp.runtime.preempt import Preempted
from otter_exp.runtime.rundir import prepare_run_dir
from otter_exp.runtime.status import (
    PipelineError,
    Products,
    StageClock,
    earlier_seconds,
    holding_run_lock,
    write_failed_status,
    write_status,
)
from otter_exp.stages.data import stage_cache, stage_collect
from otter_exp.stages.evaluate import stage_eval, write_results
from otter_exp.stages.train import stage_pretrain, stage_train
from otter_exp.validate import check_run

__all__ = ["PipelineError", "run"]  # PipelineError: what a stage raises when it cannot run as configured

ORDER = ("collect", "cache", "train", "eval")

log = logging.getLogger(__name__)


def run(cfg: DictConfig, *, on_step=None, make_env=None) -> float | None:
    """Run the stages ``cfg.stage`` selects. Returns the train-split success rate after eval, else None.

    ``on_step`` (called after each training step) and ``make_env(suite, n)`` are for tests and
    benchmarks; the command line never sets them.
    """
    validate(cfg)
    check_oracle(cfg)
    check_run(cfg)  # suites, cameras, counts, the encoder's weights: before any stage runs
    if cfg.stage == "summary":
        from otter_exp.summary import format_summary

        log.info("%s", format_summary(cfg))
        return None
    dist = D.init_distributed(str(cfg.device))
    try:
        with _quiet_unless_main(dist), holding_run_lock(cfg, dist):
            return _run(cfg, dist, on_step=on_step, make_env=make_env)
    finally:
        D.shutdown(dist)


@contextlib.contextmanager
def _quiet_unless_main(dist: D.DistInfo):
    """One log per job: ranks other than 0 log warnings and errors only (their bars are off too)."""
    root = logging.getLogger("otter_exp")
    level = root.level
    if not dist.is_main:
        root.setLevel(logging.WARNING)
    try:
        yield
    finally:
        root.setLevel(level)


def _run(cfg: DictConfig, dist: D.DistInfo, *, on_step, make_env) -> float | None:
    device = resolve_device(str(cfg.device), dist.local_rank)
    run_dir = prepare_run_dir(cfg, write=dist.is_main)  # refuses a directory holding another run
    D.barrier(dist)
    main = dist.is_main
    products = Products(run_dir, write=main)
    last = ORDER.index(cfg.stage) if cfg.stage in ORDER else len(ORDER) - 1
    clock = StageClock(earlier_seconds(run_dir))
    clock.on_stage = lambda: write_status(run_dir, main, "running", stage=cfg.stage, seconds=clock.seconds,
                                          earlier_calls=clock.earlier)
    write_status(run_dir, main, "running", stage=cfg.stage, earlier_calls=clock.earlier)
    log.info("run: %s (stage=%s, device=%s, world_size=%d)", run_dir, cfg.stage, device, dist.world_size)
    # The batched stages (cache, training) use the job's cores; evaluation keeps the entry point's
    # thread count (batch-8 inference beside the env pool's render threads).
    threads = resolve_workers(int(cfg.workers), dist.world_size)
    try:
        encoder = None
        if cfg.stage != "eval":
            with clock("collect"):
                ds = stage_collect(cfg, products, dist)
            if last >= 1:
                with clock("cache"), torch_threads(threads):
                    encoder = make_encoder(cfg, device)
                    cache = stage_cache(cfg, encoder, ds, products, dist, device)
            if last >= 2:
                with clock("train"), torch_threads(threads):
                    policy = make_policy(cfg, encoder)
                    pre = stage_pretrain(cfg, policy, encoder, run_dir, products, dist, device,
                                         on_step=on_step)
                    stage_train(cfg, policy, encoder, ds, cache, run_dir, products, dist, device,
                                on_step=on_step, pretrained=pre)
        if last < 3 or not main:
            write_status(run_dir, main, "partial", stage=cfg.stage, seconds=clock.seconds,
                         earlier_calls=clock.earlier)
            return None
        with clock("eval"):
            if encoder is None:
                encoder = make_encoder(cfg, device)
            policy = make_policy(cfg, encoder)
            episodes, summary, key = stage_eval(cfg, policy, run_dir, products, device, make_env=make_env)
        result = write_results(cfg, encoder, policy, summary, run_dir, key, products)
        log.info("stage seconds: %s", ", ".join(f"{k} {v:.0f}" for k, v in clock.seconds.items()))
        write_status(run_dir, main, "done", stage=cfg.stage, seconds=clock.seconds,
                     earlier_calls=clock.earlier)
        return result
    except Preempted as e:
        write_status(run_dir, main, "preempted", stage=cfg.stage, step=e.step, seconds=clock.seconds,
                     earlier_calls=clock.earlier)
        log.warning("%s", e)
        raise
    except BaseException as e:
        write_failed_status(run_dir, main, cfg.stage, e, seconds=clock.seconds, earlier_calls=clock.earlier)
        raise

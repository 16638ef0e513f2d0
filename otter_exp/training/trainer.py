"""The one trainer: every variant trains through ``policy.forward(batch) -> (loss, info)``.

It resumes from the latest checkpoint of the run directory, so rerunning a killed command continues
where it stopped and ends with the same numbers as an uninterrupted run: the model, optimizer,
scheduler, the global RNG (dropout), the data generator (windows, views, augmentation) and the running
loss sums are all part of the checkpoint. SIGTERM (cluster preemption) is turned into a checkpoint at
the end of the current step, then ``Preempted`` is raised.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.nn.parallel import DistributedDataParallel as DDP
from tqdm.auto import tqdm

from otter_exp.data.batches import BatchSource
from otter_exp.runtime.checkpoint import (
    CKPT_DIR,
    b64decode_tensor,
    load_latest,
    save_checkpoint,
)
from otter_exp.runtime.device import autocast
from otter_exp.runtime.distributed import DistInfo, all_reduce_mean, any_rank
from otter_exp.runtime.preempt import Preempted, SigtermFlag
from otter_exp.training.csvlog import MetricsCSV
from otter_exp.training.optim import make_optimizer, make_scheduler

METRICS = "metrics.csv"

log = logging.getLogger(__name__)


@dataclass
class TrainResult:
    step: int
    metrics: dict = field(default_factory=dict)  # the last logged row
    checkpoint: Path | None = None
    resumed_from: int = 0


def seed_everything(seed: int) -> None:
    import random

    import numpy as np

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def train(
    policy: torch.nn.Module,
    source: BatchSource,
    train_cfg,
    run_dir: str | Path,
    *,
    seed: int,
    dist: DistInfo | None = None,
    device: torch.device | str = "cpu",
    precision: str = "fp32",
    on_step: Callable[[int], None] | None = None,
) -> TrainResult:
    """Train ``policy`` for ``train_cfg.steps`` updates, resuming from ``run_dir/checkpoints``.

    ``on_step(step)`` is called after each update (tests use it to simulate a kill).
    """
    run_dir = Path(run_dir)
    dist = dist or DistInfo()
    device = torch.device(device)
    total = int(train_cfg.steps)
    rank_seed = seed * 1000 + dist.rank  # distinct streams per rank, reproducible per seed
    seed_everything(rank_seed)
    data_gen = torch.Generator().manual_seed(rank_seed + 7)

    policy.to(device)
    policy.train()
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = make_optimizer(policy, train_cfg)
    sched = make_scheduler(opt, train_cfg)
    model = policy
    if dist.enabled:
        ids = [device.index] if device.type == "cuda" else None
        model = DDP(policy, device_ids=ids, find_unused_parameters=True)

    ckpt_root = run_dir / CKPT_DIR
    start, sums = 0, {}
    # Every rank saved its own generator under its own name; rank 0's file holds them all.
    generators_all = {f"data_rank{r}": torch.Generator() for r in range(dist.world_size)}
    # The newest intact checkpoint: a damaged latest one is reported and the previous kept one used.
    latest, state = load_latest(ckpt_root, policy=policy, optimizer=opt, scheduler=sched,
                                generators=generators_all, rank=dist.rank)
    if latest is not None:
        if state["extra"].get("world_size", 1) != dist.world_size:
            raise RuntimeError(f"{latest} was written with world size {state['extra'].get('world_size')}, "
                               f"this job has {dist.world_size}; resume with the same number of processes")
        data_gen.set_state(generators_all[f"data_rank{dist.rank}"].get_state())
        if "torch_rng" in state["extra"]:  # checkpoints saved before the RNG states were kept once
            torch.set_rng_state(b64decode_tensor(state["extra"]["torch_rng"][dist.rank]))
        start, sums = int(state["step"]), dict(state["extra"].get("sums", {}))
        log.info("train: resumed from %s (step %d/%d)", latest, start, total)
        if start >= total:
            return TrainResult(step=start, metrics=state["extra"].get("last_row", {}), checkpoint=latest,
                               resumed_from=start)
    if dist.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
    csv = MetricsCSV(run_dir / METRICS, resume_step=start) if dist.is_main else None

    last_row: dict = {}
    t_last, n_last = time.perf_counter(), 0
    ckpt_path = latest

    def _save(step: int, final: bool = False) -> Path | None:
        # Gather every rank's generator and torch RNG so one file resumes the whole job.
        gens = _gather_states(data_gen.get_state(), dist)
        trngs = _gather_states(torch.get_rng_state(), dist)
        if not dist.is_main:
            return None
        all_gens = {f"data_rank{r}": _gen_from(s) for r, s in enumerate(gens)}
        extra = {"world_size": dist.world_size, "sums": sums, "last_row": last_row}
        return save_checkpoint(ckpt_root, step=step, policy=policy, optimizer=opt, scheduler=sched,
                               generators=all_gens, torch_states=trngs, extra=extra, final=final)

    bar = tqdm(total=total, initial=start, desc="train", unit="step", dynamic_ncols=True,
               disable=None if dist.is_main else True)  # None: a bar only on a terminal
    with SigtermFlag() as sigterm:
        for step in range(start, total):
            batch = source.next(data_gen).to(device)
            with autocast(device, precision):
                loss, info = model(batch)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"non-finite loss {loss.item()} at step {step}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            gnorm = torch.nn.utils.clip_grad_norm_(params, train_cfg.grad_clip)
            opt.step()
            sched.step()
            done = step + 1
            _accumulate(sums, {"loss": loss.detach(), "grad_norm": gnorm.detach(), **info}, dist)
            n_last += source.batch_size * dist.world_size
            bar.update(1)

            if done % train_cfg.log_every == 0 or done == total:
                now = time.perf_counter()
                last_row = {"step": done, "lr": opt.param_groups[0]["lr"],
                            **{k: v / sums["_n"] for k, v in sums.items() if k != "_n"},
                            "samples_per_s": n_last / max(now - t_last, 1e-9)}
                sums, t_last, n_last = {}, now, 0
                if csv is not None:
                    csv.write(last_row)
                    bar.set_postfix(loss=f"{last_row['loss']:.4f}")
                    if bar.disable:  # no bar in cluster logs: one plain line per logged row
                        log.info("train: step %d/%d loss %.4f lr %.2e %.0f samples/s", done, total,
                                 last_row["loss"], last_row["lr"], last_row["samples_per_s"])
            stop = any_rank(sigterm.set, dist, device)
            if done % train_cfg.ckpt_every == 0 or done == total or stop:
                ckpt_path = _save(done, final=done == total)
            if stop:
                bar.close()
                raise Preempted(done, ckpt_path or ckpt_root)
            if on_step is not None:
                on_step(done)
    bar.close()
    return TrainResult(step=total, metrics=last_row, checkpoint=ckpt_path, resumed_from=start)


def _accumulate(sums: dict, values: dict, dist: DistInfo) -> None:
    """Running sums of scalar metrics, averaged over ranks; kept as floats so they go into the JSON."""
    keys = sorted(k for k, v in values.items() if torch.is_tensor(v) and v.numel() == 1 or
                  isinstance(v, (int, float)))
    vec = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
    vec = all_reduce_mean(vec.to(_reduce_device(dist)), dist).cpu()
    for k, v in zip(keys, vec.tolist()):
        sums[k] = sums.get(k, 0.0) + (v if math.isfinite(v) else float("nan"))
    sums["_n"] = sums.get("_n", 0) + 1


def _reduce_device(dist: DistInfo) -> torch.device:
    import torch.distributed as tdist

    if dist.enabled and tdist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def _gather_states(state: torch.Tensor, dist: DistInfo) -> list[torch.Tensor]:
    if not dist.enabled:
        return [state]
    import torch.distributed as tdist

    out: list = [None] * dist.world_size
    tdist.all_gather_object(out, state)
    return out


def _gen_from(state: torch.Tensor) -> torch.Generator:
    g = torch.Generator()
    g.set_state(state)
    return g


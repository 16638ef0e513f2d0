"""How many CPU cores a stage may use: the root config's ``workers``.

Why: the entry point runs one torch thread on small machines (two threads made batch-1 inference
4-16x slower on the shared 2-core machine, docs/performance.md), which left half of that machine idle
in the stages that are not batch-1: demo collection (one MuJoCo scene per process) and the batched
encoder forward of the cache and the policy's training step (batch 64, 1.5x faster on two threads
than on one when the machine is free; docs/performance.md, "Cores"). ``workers`` changes how fast a
stage runs, never what it computes, so it is not part of the run's identity (runtime/rundir.py).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch

MAX_AUTO_WORKERS = 8  # auto never starts more collection processes than this (one renderer each)
ENV_OVERRIDES = ("OTTER_THREADS", "OMP_NUM_THREADS")  # an explicit thread count also bounds workers
# A collection process costs a few seconds to start (it imports torch and MuJoCo and builds its scenes),
# about what ten demos take: smaller collections are not worth a process per core.
EPISODES_PER_WORKER = 10


def resolve_workers(workers: int, world_size: int = 1) -> int:
    """The cores one process of a job may use: ``workers`` if > 0; for 0 (auto) the thread count
    the environment pins (OTTER_THREADS, else OMP_NUM_THREADS: a user sharing the machine says so
    there), else the machine's cores, at most MAX_AUTO_WORKERS, shared among the job's
    ``world_size`` ranks. Always >= 1; a negative value is refused."""
    if workers < 0:
        raise ValueError(f"workers={workers}: give 0 (auto: the machine's cores) or a positive count")
    if workers > 0:
        return workers
    for name in ENV_OVERRIDES:
        if os.environ.get(name):
            return max(1, int(os.environ[name]))
    cores = min(os.cpu_count() or 1, MAX_AUTO_WORKERS)
    return max(1, cores // max(1, world_size))


def collection_workers(workers: int, episodes: int) -> int:
    """Processes for collecting ``episodes`` demos with ``workers`` cores: at most one per
    EPISODES_PER_WORKER demos, at least 1."""
    return max(1, min(workers, episodes // EPISODES_PER_WORKER))


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[int]:
    """Run a block with ``n`` intra-op torch threads, restoring the previous count after it."""
    before = torch.get_num_threads()
    torch.set_num_threads(max(1, n))
    try:
        yield torch.get_num_threads()
    finally:
        torch.set_num_threads(before)

"""Hydra entry point: ``python -m otter_exp [overrides]``. Composes, validates, runs the stages."""

from __future__ import annotations

import os

import hydra
from omegaconf import DictConfig

from otter_exp.config import register_configs

register_configs()

SMALL_MACHINE_CORES = 4  # at or below this many cores the stages run one torch thread by default


def set_torch_threads() -> int:
    """Intra-op torch threads for this process: ``OTTER_THREADS`` if set, else ``OMP_NUM_THREADS`` if
    set, else 1 on machines with at most ``SMALL_MACHINE_CORES`` cores and torch's default elsewhere.

    Why: on the project's shared 2-core machine two threads made batch-1 inference 4-16x slower than
    one (docs/performance.md); a stage's small ops gain nothing from a second thread that another job
    is already using. Returns the thread count in effect."""
    import torch

    want = os.environ.get("OTTER_THREADS") or os.environ.get("OMP_NUM_THREADS")
    if want:
        torch.set_num_threads(max(1, int(want)))
    elif (os.cpu_count() or 1) <= SMALL_MACHINE_CORES:
        torch.set_num_threads(1)
    return torch.get_num_threads()


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    from otter_exp.pipeline import run
    from otter_exp.runtime.locks import LockHeld
    from otter_exp.validate import ConfigError

    set_torch_threads()
    try:
        return run(cfg)
    except (ConfigError, LockHeld) as e:  # the message says it all: no traceback
        raise SystemExit(f"error: {e}") from None


if __name__ == "__main__":
    main()

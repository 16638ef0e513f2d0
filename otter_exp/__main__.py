"""Hydra entry point: ``python -m otter_exp [overrides]``. Composes, validates, runs the stages."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from otter_exp.config import register_configs

register_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    from otter_exp.pipeline import run

    return run(cfg)


if __name__ == "__main__":
    main()

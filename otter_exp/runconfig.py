"""What a run derives from its composed config: the pretraining data option of OTTER-Pre, whether it
reads the privileged state (``ablation.step_input=oracle_state``), and the checks those need before any
work starts. (``config.validate`` checks the config alone; ``validate.check_run`` the world's names.)
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from otter_exp.runtime.status import PipelineError


def is_oracle(cfg: Any) -> bool:
    """Whether the step token reads the privileged state instead of images (no feature cache)."""
    return cfg.ablation.get("step_input", "vision") == "oracle_state"


def pretrain_data_config(cfg: DictConfig) -> DictConfig:
    """The composed ``pretrain_data`` (a conf/data option) with the run's cameras and the budget's
    ``train.pretrain_episodes``."""
    from otter_exp.config import DataConfig

    data = OmegaConf.merge(OmegaConf.structured(DataConfig), OmegaConf.to_container(cfg.pretrain_data))
    data.cameras = list(cfg.data.cameras)
    data.path = None  # always collected (keyed like any dataset)
    total = cfg.train.get("pretrain_episodes")
    if total is not None:
        if total < len(data.mixture):
            raise PipelineError(f"train.pretrain_episodes={total} is fewer than the {len(data.mixture)} "
                                f"suites of data option {data.name!r} (pretrain_data)")
        full = sum(int(m.episodes) for m in data.mixture)
        for m in data.mixture:
            m.episodes = max(1, round(int(m.episodes) * total / full))
    return data


def check_oracle(cfg: DictConfig) -> None:
    """oracle_state runs on suites whose privileged state is defined only (before any work starts)."""
    if not is_oracle(cfg):
        return
    from otter_exp.envs.state import check_oracle_suites

    suites = {"data.mixture": [m.suite for m in cfg.data.mixture],
              "tasks.train_suites": list(cfg.tasks.train_suites),
              "tasks.unseen_suites": list(cfg.tasks.unseen_suites)}
    if cfg.get("pretrain_data") is not None:
        suites["pretrain_data"] = [m.suite for m in pretrain_data_config(cfg).mixture]
    try:
        check_oracle_suites(suites)
    except ValueError as e:
        raise PipelineError(str(e)) from None


def check_dataset_state(cfg: DictConfig, ds, name: str) -> None:
    """An oracle_state run refuses a dataset recorded without the privileged state."""
    if is_oracle(cfg) and not getattr(ds, "state_dim", 0):
        raise PipelineError(f"ablation.step_input=oracle_state: the {name} dataset {ds.path} was recorded "
                            "without the privileged state (an older dataset or data.path); let the "
                            "pipeline recollect it (drop data.path) or use another ablation")

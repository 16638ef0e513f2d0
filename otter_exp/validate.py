"""Checks of a composed run config that need the world or the encoder registry, run before any stage.

Why: a run used to find a typo'd evaluation suite after training, a missing CLIP download after
collecting for minutes, and ``train.batch_size=0`` or ``train.log_every=0`` as a reshape error or a
``ZeroDivisionError`` deep in the trainer. ``check_run`` finds each of these at start and names the
setting and the fix. (``config.validate`` holds the checks that need nothing but the config.)
"""

from __future__ import annotations

import difflib
import os
from typing import Any


class ConfigError(ValueError):
    """A setting that cannot work; the message names it and the fix."""


# (group, key, least value, whether None is allowed)
COUNTS = (
    ("train", "steps", 1, False), ("train", "batch_size", 1, False), ("train", "log_every", 1, False),
    ("train", "ckpt_every", 1, False), ("train", "warmup_steps", 0, False),
    ("train", "cache_views", 1, False), ("train", "pretrain_steps", 1, True),
    ("train", "pretrain_episodes", 1, True),
    ("eval", "episodes_per_task", 1, False), ("eval", "num_envs", 1, False),
    ("eval", "videos_per_task", 0, False), ("tasks", "max_steps", 1, False), ("data", "max_steps", 1, True),
    ("data", "post_success_steps", 0, False), ("encoder", "image_size", 1, False),
    ("encoder", "text_tokens", 1, False), ("policy", "n_layers", 1, False), ("policy", "n_heads", 1, False),
)


def _suggest(name: str, known: list[str]) -> str:
    close = difflib.get_close_matches(name, known, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_counts(cfg: Any) -> None:
    for group, key, least, nullable in COUNTS:
        node = cfg.get(group)
        value = node.get(key) if node is not None else None
        if value is None and nullable:
            continue
        if value is None or int(value) < least:
            raise ConfigError(f"{group}.{key}={value} must be >= {least}")
    eh = cfg.eval.get("exec_horizon")
    if eh is not None and not 1 <= int(eh) <= int(cfg.policy.horizon):
        raise ConfigError(f"eval.exec_horizon={eh} must lie in [1, policy.horizon={cfg.policy.horizon}]")
    from otter_exp.runtime.device import PRECISION_SETTINGS

    cp = cfg.train.get("cache_precision")
    if cp is not None and cp not in PRECISION_SETTINGS:
        raise ConfigError(f"train.cache_precision={cp!r}: use fp32, bf16 or auto (bf16 where the device has "
                          "it in hardware)")
    if int(cfg.get("workers", 0)) < 0:
        raise ConfigError(f"workers={cfg.workers} must be >= 0 (0: auto, the machine's cores)")
    world = int(os.environ.get("WORLD_SIZE", "1"))  # torchrun's processes: each takes a share
    if cfg.train.batch_size % world:
        raise ConfigError(f"train.batch_size={cfg.train.batch_size} is not divisible by the {world} "
                          "processes of this job: choose a multiple")
    if float(cfg.tasks.control_hz) <= 0:
        raise ConfigError(f"tasks.control_hz={cfg.tasks.control_hz} must be > 0")
    for i, m in enumerate(cfg.data.mixture):
        if int(m.episodes) < 1:
            raise ConfigError(f"data.mixture[{i}] ({m.suite}): episodes={m.episodes} must be >= 1")
    if not cfg.data.mixture:
        raise ConfigError(f"data option {cfg.data.name!r} has an empty mixture: name at least one suite")


def check_suites(cfg: Any) -> None:
    """Every suite named for data or evaluation exists (evaluation suites too: a typo there used to
    surface only after training)."""
    from otter_exp.envs.tasks import SUITE_NAMES

    known = list(SUITE_NAMES)
    named = [(f"tasks.{k}", s) for k in ("train_suites", "unseen_suites") for s in cfg.tasks[k]]
    named += [(f"data.mixture[{i}]", m.suite) for i, m in enumerate(cfg.data.mixture)]
    if cfg.get("pretrain_data") is not None:
        named += [(f"pretrain_data.mixture[{i}]", m.suite) for i, m in enumerate(cfg.pretrain_data.mixture)]
    for where, suite in named:
        if suite not in known:
            raise ConfigError(f"{where}: unknown suite {suite!r}{_suggest(suite, known)}; known suites: "
                              f"{', '.join(known)}")
    if not cfg.tasks.train_suites and not cfg.tasks.unseen_suites and cfg.stage in ("eval", "all"):
        raise ConfigError("tasks.train_suites and tasks.unseen_suites are both empty: nothing to evaluate")


def check_cameras(cfg: Any) -> None:
    from otter_exp.envs.scene import CAMERAS

    cams = list(cfg.data.cameras)
    for c in cams:
        if c not in CAMERAS:
            raise ConfigError(f"data.cameras: unknown camera {c!r}{_suggest(c, list(CAMERAS))}; the scene "
                              f"has {', '.join(CAMERAS)}")
    if len(set(cams)) != len(cams):
        raise ConfigError(f"data.cameras={cams} names a camera twice")


def needs_encoder(cfg: Any) -> bool:
    return cfg.stage not in ("collect", "summary")


def check_weights(cfg: Any) -> None:
    from otter_exp.models.clip_weights import MissingWeightsError
    from otter_exp.models.clip_weights import check_weights as check

    try:
        check(cfg.encoder)
    except MissingWeightsError as e:
        raise ConfigError(str(e)) from None


def check_run(cfg: Any) -> None:
    """Everything above, in order of cost; the encoder's weights only for stages that build it."""
    check_counts(cfg)
    check_cameras(cfg)
    check_suites(cfg)
    if needs_encoder(cfg):
        check_weights(cfg)

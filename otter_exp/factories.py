"""The parts of a run, each built from the composed config in one place: the encoder, the policy, the
demo dataset and the feature cache, the evaluation's env factory and the training batches.

Why one place: the training policy, the evaluated one and the one ``load_policy`` rebuilds from a run
directory must be the same module with the same initial weights, so there is one build path
(``make_policy``) and it is seeded. This layer sits above envs, data and models (it alone passes
``envs.state.STATE_DIM`` to a model, which never imports envs) and below training, evaluation and the
pipeline, which call it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from omegaconf import DictConfig

from otter_exp.runconfig import is_oracle


def make_encoder(cfg: DictConfig, device: torch.device | str = "cpu"):
    """The run's encoder. Seeded, so that one with random weights (pretrained=none, the scratch ViT
    of no_clip_vision) is the same on every call: its feature cache and checkpoints keep matching."""
    from otter_exp.models.encoders import build_encoder

    torch.manual_seed(int(cfg.seed))
    return build_encoder(cfg.encoder, cfg.ablation).to(device)


def make_policy(cfg: DictConfig, encoder=None, *, with_encoder: bool = True):
    """The run's policy with its initial weights (seeded: the same on every rank and every rerun).

    ``encoder``: the run's (``make_encoder``), built here when None. ``with_encoder=False`` builds a
    policy that reads cached features only (no CLIP in memory: its width and grid come from the
    encoder's model config); a trainable encoder is always built."""
    from otter_exp.envs.state import STATE_DIM
    from otter_exp.models.encoders import encoder_geometry, encoder_is_trainable
    from otter_exp.models.policy import OtterPolicy

    if encoder is None and (with_encoder or encoder_is_trainable(cfg.ablation)):
        encoder = make_encoder(cfg)
    if encoder is not None:
        dim, grid = encoder.feature_dim, encoder.grid
    else:
        dim, grid = encoder_geometry(cfg.encoder, cfg.ablation)
    torch.manual_seed(int(cfg.seed))
    return OtterPolicy(cfg.policy, cfg.ablation, dim, list(cfg.data.cameras), grid=grid, encoder=encoder,
                       state_dim=STATE_DIM)


def env_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """The world env's settings of a run's evaluation (image size, cameras, time limit, control rate,
    distractors): one place for the evaluator and the tools that replay its episodes."""
    return {"image_size": int(cfg.encoder.image_size), "cameras": tuple(sorted(cfg.data.cameras)),
            "max_steps": int(cfg.tasks.max_steps), "control_hz": float(cfg.tasks.control_hz),
            "distractors": tuple(int(d) for d in cfg.tasks.distractors)}


def make_env_factory(cfg: DictConfig) -> Callable[[str, int], Any]:
    """``make(suite, n)`` -> the evaluation's batched env of ``n`` sub-envs on ``suite``: TorchRL's
    threaded env pool (``envpool``, the fastest measured: docs/performance.md)."""
    from otter_exp.envpool import make_env_pool

    def make(suite: str, n: int):
        return make_env_pool(suite, n, seed=int(cfg.seed), **env_kwargs(cfg))

    return make


def augment_params(cfg: DictConfig):
    """The training augmentation of ``cfg.train`` (None when off)."""
    from otter_exp.data.augment import AugmentParams

    return AugmentParams.from_train_cfg(cfg.train) if cfg.train.augment else None


def dataset_fields(cfg: DictConfig, data_cfg: Any = None) -> dict[str, Any]:
    """The manifest fields (and ``key``) of ``data_cfg``'s dataset (default ``cfg.data``): the run's
    encoder image size and cameras, the data option's own step limit, else ``tasks.max_steps``."""
    from otter_exp.data import collect as C

    data_cfg = cfg.data if data_cfg is None else data_cfg
    return C.key_fields(data_cfg, int(cfg.encoder.image_size), list(cfg.data.cameras),
                        C.demo_max_steps(data_cfg, cfg.tasks))


def make_dataset(cfg: DictConfig, data_cfg: Any = None, *, use_path: bool = True, collect: bool = True,
                 progress: bool = True, env_factory=None, workers: int = 1):
    """The demo dataset of ``data_cfg`` (default ``cfg.data``).

    With ``data.path`` set (and ``use_path``) that directory is opened and must match the config's
    fields (a DatasetMismatchError names those that differ; nothing is collected). Otherwise it is the
    keyed dataset under ``cfg.data_root``: reused when complete and matching, collected there when
    ``collect`` (else only opened: DDP ranks that waited for rank 0 to collect it), by ``workers``
    processes (the dataset does not depend on their number)."""
    from otter_exp.data import collect as C
    from otter_exp.data.dataset import DemoDataset

    data_cfg = cfg.data if data_cfg is None else data_cfg
    fields = dataset_fields(cfg, data_cfg)
    explicit = data_cfg.get("path") if use_path else None
    if explicit:
        return DemoDataset.open(explicit, expect=fields)
    if not collect:
        return DemoDataset.open(C.dataset_dir(cfg.data_root, data_cfg, fields["key"]), expect=fields)
    return C.load_or_collect(data_cfg, image_size=fields["image_size"], cameras=list(cfg.data.cameras),
                             max_steps=fields["max_steps"], root=cfg.data_root, progress=progress,
                             env_factory=env_factory, workers=workers)


def make_cache(cfg: DictConfig, encoder, dataset, *, device: torch.device | str = "cpu",
               progress: bool = True, log: Callable[[str], None] = print):
    """The frozen ``encoder``'s feature cache of ``dataset`` under ``cfg.data_root``: built (or
    resumed) when missing, else reused; ``train.cache_views`` augmented views per frame, one without
    augmentation."""
    from otter_exp.data.cache import build_cache

    if getattr(encoder, "trainable", False):
        raise ValueError("a trainable encoder has no feature cache: its batches carry pixels")
    aug = augment_params(cfg)
    views = int(cfg.train.cache_views) if aug is not None else 1
    from otter_exp.runtime.device import resolve_precision

    precision = resolve_precision(cfg.train.get("cache_precision"), torch.device(device),
                                  "train.cache_precision")
    return build_cache(encoder, dataset, root=cfg.data_root, encoder_name=cfg.encoder.name,
                       readout=encoder.readout, views=views, augment=aug, device=device, progress=progress,
                       log=log, precision=precision)


def make_batches(cfg: DictConfig, train_cfg: DictConfig, ds, cache, encoder, world_size: int = 1):
    """The training batches of one rank: windows of ``ds`` with the cached features of ``cache`` (a
    frozen encoder) or pixels augmented on the fly (a trainable encoder, ``cache`` None), the
    instructions' text features, and the privileged state for oracle_state."""
    from otter_exp.data.augment import Augment
    from otter_exp.data.batches import BatchSource

    if cache is not None:
        text, text_instr = (cache.text, cache.text_mask), cache.instructions
    else:
        instr = sorted(set(ds.instructions))
        with torch.no_grad():
            f_l, mask = encoder.encode_text(instr)  # (U, K, D), (U, K)
        text, text_instr = (f_l.detach().cpu(), mask.cpu()), instr
    aug = None if is_oracle(cfg) else augment_params(cfg)
    return BatchSource(
        ds, context=int(cfg.policy.context), horizon=int(cfg.policy.horizon),
        batch_size=int(train_cfg.batch_size) // world_size, cameras=sorted(cfg.data.cameras), text=text,
        text_instructions=text_instr, cache=cache,
        augment=Augment(aug) if cache is None and aug is not None else None,
        text_features=not getattr(encoder, "text_trainable", False),
        past_end=str(train_cfg.get("chunk_pad", "pad")),
        state=is_oracle(cfg),
    )

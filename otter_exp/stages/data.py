"""The data stages: the demo dataset (``collect``) and the feature cache (``cache``), each reused when
its key matches, verified in full when this run first adopts it, and recorded in products.json.

Rank 0 collects and builds; the other ranks wait at a barrier and open what it made.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import torch
from omegaconf import DictConfig

from otter_exp.runconfig import check_dataset_state, is_oracle
from otter_exp.runtime import distributed as D
from otter_exp.runtime.cores import collection_workers, resolve_workers
from otter_exp.runtime.integrity import verify_on_reuse
from otter_exp.runtime.status import Products

log = logging.getLogger(__name__)


def stage_collect(cfg: DictConfig, products: Products, dist: D.DistInfo, data_cfg=None,
                  name: str = "collect"):
    """A demo dataset (``cfg.data`` unless given): reused or collected under cfg.data_root (rank 0
    collects, the others wait); ``data.path`` names an existing one instead (it must match)."""
    from otter_exp.factories import dataset_fields, make_dataset

    data_cfg = cfg.data if data_cfg is None else data_cfg
    explicit = data_cfg.get("path") if name == "collect" else None
    fields = dataset_fields(cfg, data_cfg)
    if explicit:
        ds = make_dataset(cfg, data_cfg)  # a mismatch raises, naming the fields
    else:
        if dist.is_main:  # the other ranks only wait: rank 0 may use all the cores
            n = sum(int(m.episodes) for m in data_cfg.mixture)
            workers = collection_workers(resolve_workers(int(cfg.workers)), n)
            ds = make_dataset(cfg, data_cfg, use_path=False, workers=workers)
        D.barrier(dist)
        if not dist.is_main:
            ds = make_dataset(cfg, data_cfg, use_path=False, collect=False)
    check_dataset_state(cfg, ds, name)
    products.require_same(name, "content_hash", ds.manifest["content_hash"], "dataset content")
    fix = (f"restore {ds.path}, or drop data.path so that the pipeline collects its own dataset" if explicit
           else f"delete {ds.path} and rerun this command: the dataset is collected again")
    stamps = _verified_stamps(products.get(name), ds.files(), lambda: ds.verify(fix), ds.verified, dist,
                              f"{name}: dataset {ds.path}")
    products.set(name, {"path": str(ds.path), "key": fields["key"], "episodes": ds.n_episodes,
                        "content_hash": ds.manifest["content_hash"], "steps": len(ds), "stamps": stamps})
    log.info("%s: dataset %s (%d episodes, %d steps)", name, ds.path, ds.n_episodes, len(ds))
    return ds


def _verified_stamps(record: dict, files: dict, full_check: Callable[[], None], fresh: bool,
                     dist: D.DistInfo, what: str):
    """Rank 0 verifies a product in full when this run adopts it or its files' stamps changed since the
    run recorded them (see integrity.verify_on_reuse) -> the stamps to record; other ranks: None."""
    if not dist.is_main:
        return None
    return verify_on_reuse(files, record.get("stamps"), full_check, fresh=fresh, what=what)


def stage_cache(cfg: DictConfig, encoder, ds, products: Products, dist: D.DistInfo, device: torch.device,
                name: str = "cache"):
    """Frozen encoders: the fp16 feature cache with K augmented views. Trainable encoders: None."""
    from otter_exp.factories import make_cache

    if is_oracle(cfg):
        log.info("%s: skipped (ablation.step_input=oracle_state reads the privileged state, no images)", name)
        products.set(name, {"path": None, "reason": "oracle_state"})
        return None
    if encoder.trainable:
        log.info("%s: skipped (the encoder trains, batches carry pixels)", name)
        products.set(name, {"path": None, "reason": "trainable encoder"})
        return None
    if dist.is_main:
        cache = make_cache(cfg, encoder, ds, device=device, log=log.info)
    D.barrier(dist)
    if not dist.is_main:
        cache = make_cache(cfg, encoder, ds, device=device, progress=False, log=lambda *_: None)
    key = cache.path.name
    products.require_same(name, "key", key, "feature cache")
    stamps = _verified_stamps(products.get(name), cache.files(), cache.verify, cache.verified, dist,
                              f"{name}: feature cache {cache.path}")
    products.set(name, {"path": str(cache.path), "key": key, "bytes": cache.nbytes, "views": cache.views,
                        "stamps": stamps})
    log.info("%s: %s (%.1f MiB, %d views per frame)", name, cache.path, cache.nbytes / 2**20, cache.views)
    return cache

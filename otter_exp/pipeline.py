"""The experiment app's stages: collect -> cache -> train -> eval -> results (and ``summary``).

``run(cfg)`` takes the composed config (never Hydra's global state). ``cfg.stage`` names the last
stage to run: ``collect``, ``cache`` and ``train`` run every stage up to themselves; ``eval`` evaluates
the run's final checkpoint (it fails clearly if there is none); ``all`` does everything; ``summary``
prints the model summary and touches nothing.

Every stage reuses what exists when its key matches: the dataset (``data.collect`` keys it by the data
config), the feature cache (keyed by encoder weights, dataset hash and augmentation), training (the
latest checkpoint of the run directory, so a rerun resumes a killed run) and evaluation (the key of the
final weights and the eval config). The run directory's ``products.json`` records each product's key
and content hash; a rerun whose dataset or cache no longer has the recorded hash is refused instead of
continuing a run on other data. A run verifies the bytes of a dataset or cache in full when it first
adopts it and records cheap stamps (``integrity.verify_on_reuse``); ``stage=eval`` checks the final
weights against the hash recorded when training ended. Damage is an error naming the file and the fix.
Only rank 0 writes. ``status.json`` tells analysis what state the run is in (running, done, failed,
preempted).

Inputs that replace a stage's own product: ``data.path`` (use this existing dataset directory; it must
match the config) and ``train.init_from`` (initialise the policy from a checkpoint directory or a run
directory's final checkpoint; its architecture must match). ``pretrain_data`` (a data option composed
by Hydra, ``data@pretrain_data=pretrain``) adds OTTER-Pre's pretraining stage before training.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from otter_exp.appfiles import read_csv, read_json
from otter_exp.config import validate
from otter_exp.integrity import IntegrityError, file_digest, stable_hash, verify_on_reuse
from otter_exp.rundir import atomic_write_text, prepare_run_dir, resolve_run_dir
from otter_exp.training import distributed as D
from otter_exp.training.csvlog import interactive
from otter_exp.training.device import resolve_device
from otter_exp.validate import check_run

PRODUCTS = "products.json"
STATUS = "status.json"
ORDER = ("collect", "cache", "train", "eval")


class PipelineError(RuntimeError):
    """A stage cannot run as configured (missing product, mismatching product)."""


# ------------------------------------------------------------------------------------------ helpers


_QUIET = False  # set on ranks other than 0: one log per job


def _log(*args) -> None:
    if not _QUIET:
        print(*args, flush=True)


class Products:
    """products.json: what each stage made, under which key and content hash (rank 0 writes)."""

    def __init__(self, run_dir: Path, write: bool):
        self.path, self.write = run_dir / PRODUCTS, write
        self.data = read_json(self.path, "remove it and rerun: every product is verified again and "
                              "recorded anew", default={})

    def get(self, stage: str) -> dict:
        return self.data.get(stage, {})

    def set(self, stage: str, record: dict) -> None:
        self.data[stage] = record
        if self.write:
            atomic_write_text(self.path, json.dumps(self.data, indent=1, sort_keys=True))

    def require_same(self, stage: str, field: str, value: Any, what: str) -> None:
        old = self.get(stage).get(field)
        if old is not None and old != value:
            raise PipelineError(
                f"this run was built on {what} {old!r}, the config now gives {value!r}; a run cannot "
                "continue on other inputs: choose another out_dir (or remove the run directory)"
            )


def _status(run_dir: Path, write: bool, state: str, **kw) -> None:
    if write:
        atomic_write_text(run_dir / STATUS, json.dumps({"state": state, "time": time.time(), **kw}, indent=1))


def _failed_status(run_dir: Path, write: bool, stage: str, e: BaseException) -> None:
    """status "failed" with the reason; never raises, so that the first error is the one reported
    (on a full disk even status.json may not be writable: then a short record is written in place)."""
    error = f"{type(e).__name__}: {e}"
    try:
        _status(run_dir, write, "failed", stage=stage, error=error, traceback=traceback.format_exc(limit=8))
    except OSError:
        try:
            with open(run_dir / STATUS, "r+") as f:  # the blocks of the "running" record are reused
                f.truncate(0)
                f.write(json.dumps({"state": "failed", "time": time.time(), "stage": stage,
                                    "error": error[:1000]}))
        except OSError as e2:
            _log(f"run: could not record status failed in {run_dir / STATUS}: {e2}")


# ------------------------------------------------------------------------------------------ stages


def stage_collect(cfg: DictConfig, products: Products, dist: D.DistInfo, data_cfg=None,
                  name: str = "collect"):
    """A demo dataset (``cfg.data`` unless given): reused or collected under cfg.data_root (rank 0
    collects, the others wait)."""
    from otter_exp.data import collect as C
    from otter_exp.data.dataset import DemoDataset

    data_cfg = cfg.data if data_cfg is None else data_cfg
    image_size = int(cfg.encoder.image_size)
    cameras = list(cfg.data.cameras)
    max_steps = C.demo_max_steps(data_cfg, cfg.tasks)
    explicit = data_cfg.get("path") if name == "collect" else None
    fields = C.key_fields(data_cfg, image_size, cameras, max_steps)
    if explicit:
        ds = DemoDataset.open(explicit, expect=fields)  # a mismatch raises, naming the fields
    else:
        if dist.is_main:
            ds = C.load_or_collect(data_cfg, image_size=image_size, cameras=cameras, max_steps=max_steps,
                                   root=cfg.data_root)
        D.barrier(dist)
        if not dist.is_main:
            ds = DemoDataset.open(C.dataset_dir(cfg.data_root, data_cfg, fields["key"]), expect=fields)
    _check_dataset_state(cfg, ds, name)
    products.require_same(name, "content_hash", ds.manifest["content_hash"], "dataset content")
    fix = (f"restore {ds.path}, or drop data.path so that the pipeline collects its own dataset" if explicit
           else f"delete {ds.path} and rerun this command: the dataset is collected again")
    stamps = _verified_stamps(products.get(name), ds.files(), lambda: ds.verify(fix), ds.verified, dist,
                              f"{name}: dataset {ds.path}")
    products.set(name, {"path": str(ds.path), "key": fields["key"], "episodes": ds.n_episodes,
                        "content_hash": ds.manifest["content_hash"], "steps": len(ds), "stamps": stamps})
    _log(f"{name}: dataset {ds.path} ({ds.n_episodes} episodes, {len(ds)} steps)")
    return ds


def _verified_stamps(record: dict, files: dict, full_check, fresh: bool, dist: D.DistInfo, what: str):
    """Rank 0 verifies a product in full when this run adopts it or its files' stamps changed since the
    run recorded them (see integrity.verify_on_reuse) -> the stamps to record; other ranks: None."""
    if not dist.is_main:
        return None
    return verify_on_reuse(files, record.get("stamps"), full_check, fresh=fresh, log=_log, what=what)


def _augment_params(cfg: DictConfig):
    from otter_exp.data.augment import AugmentParams

    return AugmentParams.from_train_cfg(cfg.train) if cfg.train.augment else None


def stage_cache(cfg: DictConfig, encoder, ds, products: Products, dist: D.DistInfo, device: torch.device,
                name: str = "cache"):
    """Frozen encoders: the fp16 feature cache with K augmented views. Trainable encoders: None."""
    from otter_exp.data.cache import build_cache

    if _oracle(cfg):
        _log(f"{name}: skipped (ablation.step_input=oracle_state reads the privileged state, no images)")
        products.set(name, {"path": None, "reason": "oracle_state"})
        return None
    if encoder.trainable:
        _log(f"{name}: skipped (the encoder trains, batches carry pixels)")
        products.set(name, {"path": None, "reason": "trainable encoder"})
        return None
    aug = _augment_params(cfg)
    views = int(cfg.train.cache_views) if aug is not None else 1
    kw = dict(root=cfg.data_root, encoder_name=cfg.encoder.name, readout=encoder.readout, views=views,
              augment=aug, device=device, log=_log)
    if dist.is_main:
        cache = build_cache(encoder, ds, progress=interactive(), **kw)
    D.barrier(dist)
    if not dist.is_main:
        cache = build_cache(encoder, ds, progress=False, **{**kw, "log": lambda *_: None})
    key = cache.path.name
    products.require_same(name, "key", key, "feature cache")
    stamps = None
    if cache.files():
        stamps = _verified_stamps(products.get(name), cache.files(), cache.verify, cache.verified, dist,
                                  f"{name}: feature cache {cache.path}")
    else:
        _log(f"{name}: feature cache {cache.path} was built before content hashes were recorded, so its "
             "content cannot be verified; delete it to rebuild it with hashes")
    products.set(name, {"path": str(cache.path), "key": key, "bytes": cache.nbytes, "views": views,
                        "stamps": stamps})
    _log(f"{name}: {cache.path} ({cache.nbytes / 2**20:.1f} MiB, {views} views per frame)")
    return cache


def chunk_stats(ds, horizon: int) -> dict:
    """Normalisation stats of what the policy predicts: H-step chunk targets (not one-step actions)."""
    from otter_exp.data.windows import WindowSampler, action_chunks

    eps = ds.episodes
    sampler = WindowSampler(eps["start"].to_numpy(), eps["length"].to_numpy(), 1, horizon)
    w = sampler.windows_at(torch.arange(sampler.num_frames))
    proprio, target = ds.td["proprio"].clone(), ds.td["target"].clone()
    chunks = action_chunks(proprio, target, w)[w.chunk_mask]  # (M, 10) valid targets only
    # Per-step proprio statistics are the dataset's own (stats.json, written with it).
    own = (getattr(ds, "stats", None) or {}).get("proprio")
    proprio_stats = ({"mean": list(own["mean"]), "std": list(own["std"])} if own else
                     {"mean": proprio.mean(0).tolist(), "std": proprio.std(0).tolist()})
    stats = {
        "action": {"mean": chunks.mean(0).tolist(), "std": chunks.std(0).tolist()},
        "proprio": proprio_stats,
    }
    if getattr(ds, "state_dim", 0):
        state = ds.td["state"].clone()  # (N, S)
        stats["state"] = {"mean": state.mean(0).tolist(), "std": state.std(0).tolist()}
    return stats


def build_policy(cfg: DictConfig, encoder):
    from otter_exp.evaluation.load import build_run_policy

    return build_run_policy(cfg, encoder)


def _weights_hash(ckpt_dir: Path) -> str:
    from otter_exp.training.checkpoint import WEIGHTS

    return file_digest(ckpt_dir / WEIGHTS, "sha256", 16)


def _init_from(policy, source: str) -> Path:
    """Load trainable weights from a checkpoint directory or a run directory's latest checkpoint."""
    from otter_exp.training.checkpoint import latest_checkpoint, load_checkpoint

    src = Path(source)
    ckpt = latest_checkpoint(src / "checkpoints") if (src / "checkpoints").is_dir() else src
    if ckpt is None or not (ckpt / "state.json").is_file():
        raise PipelineError(f"train.init_from={source!r} holds no checkpoint")
    load_checkpoint(ckpt, policy=policy)
    return ckpt


def _fit(cfg, train_cfg, policy, encoder, ds, cache, out_dir: Path, dist: D.DistInfo, device: torch.device,
         on_step=None, init=None):
    """One training run into ``out_dir`` (resumed if it has a checkpoint). On a fresh start the policy
    gets the data's normalisation stats, then ``init(policy)`` may load weights (finetuning)."""
    from otter_exp.data.augment import Augment
    from otter_exp.training.batches import BatchSource
    from otter_exp.training.checkpoint import has_checkpoint, latest_checkpoint
    from otter_exp.training.trainer import CKPT_DIR, train

    world = dist.world_size
    if train_cfg.batch_size % world:
        raise PipelineError(f"train.batch_size={train_cfg.batch_size} is not divisible by {world} processes")
    if not has_checkpoint(out_dir / CKPT_DIR):
        if init is not None:
            init(policy)
        policy.set_stats(chunk_stats(ds, int(cfg.policy.horizon)))  # this data's statistics
    if cache is not None:
        text, text_instr = (cache.text, cache.text_mask), cache.instructions
    else:
        instr = sorted(set(ds.instructions))
        with torch.no_grad():
            f_l, mask = encoder.encode_text(instr)
        text, text_instr = (f_l.detach().cpu(), mask.cpu()), instr
    aug = None if _oracle(cfg) else _augment_params(cfg)
    source = BatchSource(
        ds, context=int(cfg.policy.context), horizon=int(cfg.policy.horizon),
        batch_size=int(train_cfg.batch_size) // world, cameras=sorted(cfg.data.cameras), text=text,
        text_instructions=text_instr, cache=cache,
        augment=Augment(aug) if cache is None and aug is not None else None,
        text_features=not getattr(encoder, "text_trainable", False),
        past_end=str(train_cfg.get("chunk_pad", "pad")),
        state=_oracle(cfg),
    )
    res = train(policy, source, train_cfg, out_dir, seed=int(cfg.seed), dist=dist, device=device,
                precision=cfg.precision, on_step=on_step, log=_log)
    final = latest_checkpoint(out_dir / CKPT_DIR) if dist.is_main else None
    return res, final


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
    res, final = _fit(cfg, train_cfg, policy, encoder, ds, cache, run_dir / "pretrain", dist, device,
                      on_step=on_step)
    if dist.is_main:
        products.set("pretrain", {"checkpoint": str(final), "step": res.step, "weights": _weights_hash(final),
                                  "final_metrics": res.metrics})
    return run_dir / "pretrain"


def stage_train(cfg, policy, encoder, ds, cache, run_dir: Path, products: Products, dist: D.DistInfo,
                device: torch.device, on_step=None, pretrained: Path | None = None):
    sources = [str(pretrained)] if pretrained is not None else []
    if cfg.train.get("init_from"):
        sources.append(str(cfg.train.init_from))
    if len(sources) > 1:  # validate() refuses the config first
        raise PipelineError("pretrain_data and train.init_from both initialise the policy; use one")

    def init(p):
        src = _init_from(p, sources[0])
        _log(f"train: initialised from {src}")

    res, final = _fit(cfg, cfg.train, policy, encoder, ds, cache, run_dir, dist, device, on_step=on_step,
                      init=init if sources else None)
    if dist.is_main:
        products.set("train", {"checkpoint": str(final), "step": res.step, "weights": _weights_hash(final),
                               "final_metrics": res.metrics})
    return res


def _make_env_factory(cfg: DictConfig):
    from otter_exp.envs import make_batched_env

    def make(suite: str, n: int):
        return make_batched_env(suite, n, parallel=bool(cfg.eval.parallel), seed=int(cfg.seed),
                                image_size=int(cfg.encoder.image_size), cameras=sorted(cfg.data.cameras),
                                max_steps=int(cfg.tasks.max_steps), control_hz=float(cfg.tasks.control_hz),
                                distractors=tuple(int(d) for d in cfg.tasks.distractors))

    return make


def stage_eval(cfg, policy, run_dir: Path, products: Products, device: torch.device, make_env=None):
    """Evaluate the final checkpoint into the evaluation's own folder (``evaluation.results``), reusing
    it when this evaluation (same weights, eval and tasks settings, seed, precision) already finished.
    -> (episodes, summary, key)."""
    from otter_exp.envs.tasks import get_suite
    from otter_exp.evaluation import results as R
    from otter_exp.evaluation.evaluator import EvalPreempted, evaluate, plan_episodes
    from otter_exp.training.checkpoint import (
        STATE,
        WEIGHTS,
        DamagedCheckpointError,
        latest_checkpoint,
        load_checkpoint,
    )
    from otter_exp.training.trainer import CKPT_DIR

    ckpt = latest_checkpoint(run_dir / CKPT_DIR)
    fix = (f"delete {ckpt} and rerun with stage=train (or all): training resumes from the previous kept "
           "checkpoint (from the start if none is left) and trains the remaining steps again")
    state = read_json(ckpt / STATE, fix, default={}) if ckpt else {}
    if not state.get("final"):
        raise PipelineError(f"{run_dir} has no final checkpoint to evaluate: run stage=train (or all) first")
    weights = _weights_hash(ckpt)  # a full read of the weights, compared with the hash recorded by training
    recorded = products.get("train")
    same_ckpt = Path(recorded.get("checkpoint") or "").name == ckpt.name
    if same_ckpt and recorded.get("weights") not in (None, weights):
        raise IntegrityError(f"the final weights {ckpt / WEIGHTS} are damaged: sha256 {weights}... differs "
                             f"from {recorded['weights']}... recorded in {products.path} when training "
                             f"ended; {fix}")
    try:
        load_checkpoint(ckpt, policy=policy)  # also checks the files against state.json's digests
    except DamagedCheckpointError as err:
        raise DamagedCheckpointError(f"{err}; {fix}") from err
    policy.to(device)
    e = cfg.eval
    key = {"weights": weights, "eval": OmegaConf.to_container(e, resolve=True),
           "tasks": OmegaConf.to_container(cfg.tasks, resolve=True), "seed": int(cfg.seed)}
    if cfg.precision != "fp32":  # in the key only when set: float32 evaluations keep their keys
        policy.set_inference_dtype(cfg.precision)
        key["precision"] = cfg.precision
    R.adopt_legacy(run_dir, log=_log)
    out = R.eval_dir(run_dir, key)
    if (out / R.SUMMARY).is_file():
        _log(f"eval: reusing {out}")
        redo = f"remove {out} and rerun: the evaluation runs again"
        return (read_csv(out / R.EPISODES, redo, keep_default_na=False), read_csv(out / R.SUMMARY, redo),
                key)
    splits = {"train": [(s, len(get_suite(s))) for s in cfg.tasks.train_suites],
              "unseen": [(s, len(get_suite(s))) for s in cfg.tasks.unseen_suites]}
    plan = plan_episodes({k: v for k, v in splits.items() if v}, episodes_per_task=int(e.episodes_per_task),
                         seed=int(cfg.seed), videos_per_task=int(e.videos_per_task))
    t0 = time.perf_counter()
    R.record(run_dir, key, "running")
    try:
        episodes, summary = evaluate(
            policy, plan, make_env=make_env or _make_env_factory(cfg), out_dir=out, eval_key=key,
            num_envs=int(e.num_envs), cameras=sorted(cfg.data.cameras), max_steps=int(cfg.tasks.max_steps),
            device=device, video_format=e.video_format, fps=float(cfg.tasks.control_hz),
            show_progress=interactive(), log=_log, groups=int(e.groups))
    except EvalPreempted as err:
        R.record(run_dir, key, "preempted", episodes=err.episodes)
        raise
    products.set("eval", {"key": stable_hash(key), "dir": str(out), "episodes": len(episodes),
                          "seconds": round(time.perf_counter() - t0, 1)})
    return episodes, summary, key


def print_summary(cfg: DictConfig) -> None:
    from otter_exp.envs.state import STATE_DIM
    from otter_exp.models.summary import format_summary

    _log(format_summary(cfg, state_dim=STATE_DIM))


def _oracle(cfg: DictConfig) -> bool:
    return cfg.ablation.get("step_input", "vision") == "oracle_state"


def check_oracle(cfg: DictConfig) -> None:
    """oracle_state runs on suites whose privileged state is defined only (before any work starts)."""
    if not _oracle(cfg):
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


def _check_dataset_state(cfg: DictConfig, ds, name: str) -> None:
    if _oracle(cfg) and not getattr(ds, "state_dim", 0):
        raise PipelineError(f"ablation.step_input=oracle_state: the {name} dataset {ds.path} was recorded "
                            "without the privileged state (an older dataset or data.path); let the "
                            "pipeline recollect it (drop data.path) or use another ablation")


# ------------------------------------------------------------------------------------------ run


def run(cfg: DictConfig, *, on_step=None, make_env=None) -> float | None:
    """Run the stages ``cfg.stage`` selects. Returns the train-split success rate after eval, else None.

    ``on_step`` (called after each training step) and ``make_env(suite, n)`` are for tests and
    benchmarks; the command line never sets them.
    """
    validate(cfg)
    check_oracle(cfg)
    check_run(cfg)  # suites, cameras, counts, the encoder's weights: before any stage runs
    if cfg.stage == "summary":
        print_summary(cfg)
        return None
    global _QUIET
    dist = D.init_distributed(str(cfg.device))
    _QUIET = not dist.is_main
    try:
        with _run_lock(cfg, dist):
            return _run(cfg, dist, on_step=on_step, make_env=make_env)
    finally:
        D.shutdown(dist)


@contextlib.contextmanager
def _run_lock(cfg: DictConfig, dist: D.DistInfo):
    """Rank 0 holds the run directory's lock for the whole call; a second process on it is refused,
    naming the holder, before it writes anything (its status included)."""
    if not dist.is_main:
        yield
        return
    from otter_exp.locks import run_lock

    run_dir = resolve_run_dir(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    with run_lock(run_dir, log=_log):
        yield


class _StageClock:
    """Wall seconds per stage of this call (logged, and kept in status.json)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = round(time.perf_counter() - t0, 1)


def _encoder(cfg: DictConfig, device: torch.device):
    from otter_exp.evaluation.load import build_run_encoder

    return build_run_encoder(cfg, device)


def _run(cfg: DictConfig, dist: D.DistInfo, *, on_step, make_env) -> float | None:
    from otter_exp.training.trainer import Preempted

    device = resolve_device(str(cfg.device), dist.local_rank)
    run_dir = prepare_run_dir(cfg, write=dist.is_main)  # refuses a directory holding another run
    D.barrier(dist)
    main = dist.is_main
    products = Products(run_dir, write=main)
    last = ORDER.index(cfg.stage) if cfg.stage in ORDER else len(ORDER) - 1
    _status(run_dir, main, "running", stage=cfg.stage)
    _log(f"run: {run_dir} (stage={cfg.stage}, device={device}, world_size={dist.world_size})")
    clock = _StageClock()
    try:
        encoder = None
        if cfg.stage != "eval":
            with clock("collect"):
                ds = stage_collect(cfg, products, dist)
            if last >= 1:
                with clock("cache"):
                    encoder = _encoder(cfg, device)
                    cache = stage_cache(cfg, encoder, ds, products, dist, device)
            if last >= 2:
                with clock("train"):
                    policy = build_policy(cfg, encoder)
                    pre = stage_pretrain(cfg, policy, encoder, run_dir, products, dist, device,
                                         on_step=on_step)
                    stage_train(cfg, policy, encoder, ds, cache, run_dir, products, dist, device,
                                on_step=on_step, pretrained=pre)
        if last < 3 or not main:
            _status(run_dir, main, "partial", stage=cfg.stage, seconds=clock.seconds)
            return None
        with clock("eval"):
            if encoder is None:
                encoder = _encoder(cfg, device)
            policy = build_policy(cfg, encoder)
            episodes, summary, key = stage_eval(cfg, policy, run_dir, products, device, make_env=make_env)
        result = _results(cfg, encoder, policy, summary, run_dir, key, products)
        _log("stage seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in clock.seconds.items()))
        _status(run_dir, main, "done", stage=cfg.stage, seconds=clock.seconds)
        return result
    except Preempted as e:
        _status(run_dir, main, "preempted", stage=cfg.stage, step=e.step)
        _log(str(e))
        raise
    except BaseException as e:
        _failed_status(run_dir, main, cfg.stage, e)
        raise


def _results(cfg, encoder, policy, summary, run_dir: Path, key: dict, products: Products) -> float | None:
    """results.json in the evaluation's folder, which then becomes the run's latest evaluation."""
    from otter_exp.evaluation import results as R
    from otter_exp.evaluation.metrics import REASONS, format_table, reason_column

    split = summary[summary["level"] == "split"].set_index("split")
    res = {
        "success": {s: float(split.loc[s, "success_mean"]) for s in split.index},
        "success_stderr": {s: float(split.loc[s, "success_stderr"]) for s in split.index},
        "score": {s: float(split.loc[s, "score_mean"]) for s in split.index},
        "gflops_per_image": 0.0 if _oracle(cfg) else encoder.flops_per_image() / 1e9,  # oracle: no images
        "trainable_params": sum(p.numel() for p in policy.parameters() if p.requires_grad),
        "train": products.get("train").get("final_metrics", {}),
        # why episodes ended: share per reason, and the first grasp's mean xy distance to the target (m)
        "end_reasons": {s: {r: float(split.loc[s, reason_column(r)]) for r in REASONS
                            if reason_column(r) in split.columns} for s in split.index},
        "grasp_xy_mean": {s: float(split.loc[s, "grasp_xy_mean"]) for s in split.index
                          if "grasp_xy_mean" in split.columns},
    }
    out = R.eval_dir(run_dir, key)
    results_file = out / R.RESULTS
    try:
        kept = json.loads(results_file.read_text())
    except (OSError, ValueError):
        kept = None  # none yet, or damaged: written (again)
    if kept != res:  # a reused evaluation keeps its file as it is
        atomic_write_text(results_file, json.dumps(res, indent=1))
    R.record(run_dir, key, "done")
    _log(f"\nresults ({out}):\n" + format_table(summary))
    sys.stdout.flush()
    return res["success"].get("train")

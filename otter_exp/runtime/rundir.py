"""Run directories: named by what the run is, so that rerunning a command finds (and resumes) it.

A run directory is ``<out_root>/<encoder>-<policy>-<ablation>-<data>-s<seed>-<hash>``, where the hash
covers the resolved config minus the keys that do not change what is computed (the stage, paths,
devices, the worker count, the evaluation's settings: ``eval`` and which suites ``tasks`` evaluates).
Two different jobs started in the same second therefore never share a directory, and every rank of
one DDP job computes the same one. A directory that already holds a different run is refused.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from otter_exp.runtime.appfiles import read_json
from otter_exp.runtime.integrity import stable_hash
from otter_exp.runtime.locks import RUN_LOCK

# Keys that select what to do or where, not what is computed.
VOLATILE_KEYS = ("stage", "device", "out_root", "out_dir", "data_root", "precision", "workers")
CONFIG_FILE = "config.yaml"
IDENTITY_FILE = "run.json"


class RunDirError(RuntimeError):
    pass


# tasks.* keys that choose what is evaluated, not what is trained: the training data is data.*
# (its mixture of suites), and tasks.max_steps, the demos' default time limit, stays in the identity.
# Why: a typo in an evaluation suite must not turn the corrected command into "a different run".
EVAL_TASK_KEYS = ("name", "train_suites", "unseen_suites", "distractors", "control_hz")


# (group, key) of settings added after runs existed, left out of the identity while unset (None), so
# that adding them did not rename every earlier run: the runs made before are the runs with them unset.
UNSET_OPTIONAL_KEYS = (("data", "dart_fade"), ("pretrain_data", "dart_fade"), ("train", "cache_precision"))


def identity(cfg: DictConfig) -> dict:
    """The part of the config that defines a run (everything but VOLATILE_KEYS and the evaluation's
    settings: ``eval`` and the EVAL_TASK_KEYS of ``tasks``)."""
    return _strip(OmegaConf.to_container(cfg, resolve=True))


def _strip(d: dict) -> dict:
    d = {k: v for k, v in d.items() if k not in VOLATILE_KEYS and k != "eval"}
    for group, key in UNSET_OPTIONAL_KEYS:
        if isinstance(d.get(group), dict) and d[group].get(key, 0) is None:
            d[group] = {k: v for k, v in d[group].items() if k != key}
    if isinstance(d.get("tasks"), dict):
        d["tasks"] = {k: v for k, v in d["tasks"].items() if k not in EVAL_TASK_KEYS}
    return d


def run_name(cfg: DictConfig) -> str:
    h = stable_hash(identity(cfg))
    return f"{cfg.encoder.name}-{cfg.policy.name}-{cfg.ablation.name}-{cfg.data.name}-s{cfg.seed}-{h}"


def resolve_run_dir(cfg: DictConfig) -> Path:
    """``out_dir``, else ``<out_root>/<run name>``; a run made before the evaluation's settings left the
    identity (its name hashes them) is found by its identity and reused."""
    if cfg.out_dir:
        return Path(cfg.out_dir)
    path = Path(cfg.out_root) / run_name(cfg)
    if not path.exists():
        ident = identity(cfg)
        prefix = path.name.rsplit("-", 1)[0]
        for old in sorted(Path(cfg.out_root).glob(f"{prefix}-*")):
            if _stored_identity(old) == ident:
                return old
    return path


def _stored_identity(run_dir: Path) -> dict | None:
    """The identity recorded in ``run_dir/run.json`` under today's rule; None if unreadable (a
    candidate of ``resolve_run_dir``, which passes over it)."""
    try:
        record = json.loads((run_dir / IDENTITY_FILE).read_text())
        return _identity_under_today_rule(record)
    except (OSError, ValueError, AttributeError):
        return None


def _identity_under_today_rule(record: dict) -> dict:
    """A run.json record's identity under today's rule, with the defaults of keys added since it was
    written (what that run computed with: ``config.fill_defaults``)."""
    from otter_exp.config import fill_defaults

    stored = record.get("identity", {})
    filled = OmegaConf.to_container(fill_defaults(OmegaConf.create(stored)))
    return _strip(filled)


def prepare_run_dir(cfg: DictConfig, write: bool = True) -> Path:
    """Create (or reopen) the run directory and save the resolved config next to it.

    Raises RunDirError if the directory holds a different run; nothing is overwritten then.
    """
    run_dir = resolve_run_dir(cfg)
    ident = identity(cfg)
    ident_hash = stable_hash(ident, 40)
    id_file = run_dir / IDENTITY_FILE
    if id_file.exists():
        old = read_json(id_file, f"it records which run {run_dir} holds: restore it, or choose another "
                        "out_dir (or remove the run directory) to start the run over")
        stored = _identity_under_today_rule(old)
        if old.get("hash") != ident_hash and stable_hash(stored, 40) != ident_hash:
            diff = _diff_keys(stored, ident)
            raise RunDirError(
                f"{run_dir} holds a different run (differing keys: {', '.join(diff) or 'unknown'}); "
                "choose another out_dir or remove it"
            )
    elif run_dir.exists() and any(p.name != RUN_LOCK for p in run_dir.iterdir()) and write:
        raise RunDirError(f"{run_dir} is not empty and holds no {IDENTITY_FILE}: not an otter-exp run")
    if write:
        run_dir.mkdir(parents=True, exist_ok=True)
        if not id_file.exists():
            atomic_write_text(id_file, json.dumps({"hash": ident_hash, "identity": ident}, indent=1))
        atomic_write_text(run_dir / CONFIG_FILE, OmegaConf.to_yaml(cfg, resolve=True))
    return run_dir


def _diff_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for k in sorted(set(a) | set(b)):
            out += _diff_keys(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def atomic_write_text(path: Path, text: str) -> None:
    """Write then rename, so a crash never leaves a half-written file under the final name."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # e.g. a full disk: no half-written temp file left behind
        raise

"""Where a run's evaluations live: one folder per distinct evaluation, and an index naming them.

Why: evaluating a run again with other settings (another eval option, other suites, bf16) used to
overwrite ``eval/episodes.csv``, ``summary.csv`` and ``results.json``. Each evaluation now writes into
``eval/<eval name>-<key>/`` (the key hashes the weights, the eval and tasks settings, the seed and the
precision: ``pipeline.stage_eval``), so no evaluation overwrites another, and a rerun of the same one
reuses or resumes its own folder. ``eval/index.json`` lists them with their settings and names the
latest finished one (``latest``), which is what readers take by default::

    eval/index.json            {"latest": "cpu-1a2b3c4d5e", "evaluations": {folder: record}}
    eval/<name>-<key>/         episodes.csv, summary.csv, results.json, eval_key.json, videos/
                               (episodes.partial.csv while it runs)

Runs evaluated before this layout have ``eval/episodes.csv`` directly; ``find_eval`` returns ``eval/``
for them, and ``adopt_legacy`` moves such an evaluation into its keyed folder when the run is next
evaluated.
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

from otter_exp.runtime.appfiles import read_json
from otter_exp.runtime.integrity import stable_hash
from otter_exp.runtime.rundir import atomic_write_text

EVAL_DIR = "eval"
INDEX = "index.json"
KEY_FILE = "eval_key.json"
RESULTS = "results.json"
SUMMARY = "summary.csv"
EPISODES = "episodes.csv"
_LEGACY = (EPISODES, SUMMARY, KEY_FILE, "episodes.partial.csv", "videos")

log = logging.getLogger(__name__)


def folder_name(key: dict) -> str:
    """``<eval option name>-<hash of the key>``: readable, and distinct for distinct settings."""
    name = str((key.get("eval") or {}).get("name") or "eval")
    return f"{name}-{stable_hash(key)}"


# eval.* keys that change how the policy executes its chunks -> OtterPolicy.set_execution's arguments
EXECUTION_KEYS = {"exec_horizon": "exec_horizon", "ensemble": "ensemble", "ensemble_k": "k"}


def eval_label(key: dict) -> str:
    """The index's name of an evaluation: the eval option's name, plus its execution overrides when
    set (``cpu+exec_horizon=4``), so that selecting ``cpu`` never picks an evaluation that ran
    the policy under another execution rule."""
    e = key.get("eval") or {}
    extra = "".join(f"+{k}={e[k]}" for k in EXECUTION_KEYS if e.get(k) is not None)
    return f"{e.get('name')}{extra}" if e.get("name") is not None else None


def eval_dir(run_dir: str | Path, key: dict) -> Path:
    return Path(run_dir) / EVAL_DIR / folder_name(key)


def read_index(run_dir: str | Path) -> dict:
    fix = "delete it: the next evaluation of the run writes it again (its evaluation folders are kept)"
    return read_json(Path(run_dir) / EVAL_DIR / INDEX, fix, default={"latest": None, "evaluations": {}})


def record(run_dir: str | Path, key: dict, state: str, **info) -> None:
    """Enter (or update) this evaluation in the index; a finished one becomes ``latest``."""
    index = read_index(run_dir)
    folder = folder_name(key)
    tasks = key.get("tasks") or {}
    old = index["evaluations"].get(folder, {})
    entry = {**old, "key": stable_hash(key), "state": state,
             "eval": eval_label(key),
             "episodes_per_task": (key.get("eval") or {}).get("episodes_per_task"),
             "train_suites": tasks.get("train_suites"), "unseen_suites": tasks.get("unseen_suites"),
             "precision": key.get("precision", "fp32"), "weights": key.get("weights"), **info}
    latest = folder if state == "done" else index.get("latest")
    if entry == old and latest == index.get("latest"):
        return  # a reused evaluation: the index stays as it is, its time included
    index["evaluations"][folder] = {**entry, "time": time.time()}  # when it reached this state
    index["latest"] = latest
    out = Path(run_dir) / EVAL_DIR
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / INDEX, json.dumps(index, indent=1, sort_keys=True))


def find_eval(run_dir: str | Path, select: str | None = None) -> Path | None:
    """The folder of a finished evaluation of this run: ``select`` None takes the index's latest; an
    eval option name (``paper``) takes the latest finished evaluation of that name; a folder name
    takes that folder. A run of the old layout gives ``eval/`` (whatever ``select`` is, if its config
    agrees). None: no such evaluation."""
    run_dir = Path(run_dir)
    index = read_index(run_dir)
    done = {k: v for k, v in index["evaluations"].items()
            if v.get("state") == "done" and (run_dir / EVAL_DIR / k / EPISODES).is_file()}
    if done:
        newest = max(done, key=lambda k: done[k]["time"])
        if select is None:
            pick = index.get("latest") if index.get("latest") in done else newest
        elif select in done:
            pick = select
        else:
            named = [k for k, v in done.items() if v.get("eval") == select]
            pick = max(named, key=lambda k: done[k]["time"]) if named else None
        return run_dir / EVAL_DIR / pick if pick else None
    legacy = run_dir / EVAL_DIR
    if (legacy / EPISODES).is_file() and (select is None or _legacy_eval_name(run_dir) == select):
        return legacy
    return None


def _legacy_eval_name(run_dir: Path) -> str | None:
    from omegaconf import OmegaConf

    f = run_dir / "config.yaml"
    return str(OmegaConf.load(f).get("eval", {}).get("name")) if f.is_file() else None


def adopt_legacy(run_dir: str | Path) -> None:
    """Move an evaluation of the old layout (``eval/eval_key.json`` next to its files) into its keyed
    folder and the index, so that it is reused and never overwritten by another evaluation."""
    run_dir = Path(run_dir)
    legacy = run_dir / EVAL_DIR
    key_file = legacy / KEY_FILE
    if not key_file.is_file():
        return
    try:
        key = json.loads(key_file.read_text())
    except ValueError:
        return  # a torn key file: its evaluation cannot be matched; leave it where it is
    dest = eval_dir(run_dir, key)
    dest.mkdir(parents=True, exist_ok=True)
    for name in _LEGACY:
        if (legacy / name).exists():
            os.replace(legacy / name, dest / name)
    if (run_dir / RESULTS).is_file() and (dest / SUMMARY).is_file():
        os.replace(run_dir / RESULTS, dest / RESULTS)
    record(run_dir, key, "done" if (dest / SUMMARY).is_file() else "partial")
    log.info("eval: moved the earlier evaluation into %s", dest)

"""Load a folder of runs (a sweep's out_root) into tidy DataFrames.

A run is any directory holding ``run.json`` (written by otter_exp.runtime.rundir). Its state comes from
``status.json`` (written by the pipeline) and the presence of a finished evaluation; a run that failed
or never finished is kept as a row with its reason, so that tables can report it instead of averaging it
away. A run may hold several evaluations (``otter_exp.evaluation.results``: one folder each); the
latest finished one is read unless ``evaluation`` names an eval option (``paper``) or a folder, and its
own settings (``eval.*``, ``tasks.*`` from its ``eval_key.json``) replace the run config's in the row.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from omegaconf import OmegaConf

from otter_exp.evaluation.results import EPISODES, KEY_FILE, find_eval
from otter_exp.runtime.appfiles import AppFileError

EPISODE_COLUMNS = ("task", "split", "score", "success", "length")
EVAL_HELP = ("which evaluation of each run: an eval option name (e.g. paper) or an eval/ folder name; "
             "default: each run's latest finished one")


@dataclass
class Runs:
    runs: pd.DataFrame  # one row per run: run_dir, state, error, label, flattened config keys
    episodes: pd.DataFrame  # one row per evaluated episode, with the run's columns joined
    configs: dict[str, dict]  # run_dir -> resolved config (nested dict)


def flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, list):
            out[key] = json.dumps(v, sort_keys=True)
        else:
            out[key] = v
    return out


def run_label(cfg: dict) -> str:
    """The table row of a run: its sweep variant if it has one, else the ablation (and a non-base policy)."""
    if cfg.get("variant"):
        return str(cfg["variant"])
    label = cfg["ablation"]["name"]
    if label == "none":  # the full model's ablation name before issue 14
        label = "otter"
    if cfg["policy"]["name"] not in ("base", "base_narrow"):  # the paper's and the CPU default
        label += f"+{cfg['policy']['name']}"
    return label


def _state(run_dir: Path, ev: Path | None, evaluation: str | None) -> tuple[str, str]:
    status = run_dir / "status.json"
    if status.exists():
        try:
            s = json.loads(status.read_text())
        except json.JSONDecodeError as e:
            return "broken", f"{status} is not valid JSON ({e}): rerun the run's command to rewrite it"
        state, error = s.get("state", "unknown"), s.get("error") or ""
    else:
        state, error = "unknown", "no status.json"
    if state == "done" and ev is None:
        which = f"evaluation {evaluation!r}" if evaluation else "finished evaluation"
        state, error = "incomplete", f"no {which} (eval/index.json, eval/episodes.csv)"
    return state, error


def _evaluated_settings(ev: Path) -> dict:
    """The eval.* and tasks.* an evaluation ran with (its eval_key.json), flattened; {} if unknown."""
    f = ev / KEY_FILE
    if not f.is_file():
        return {}
    key = json.loads(f.read_text())
    return flatten({k: key[k] for k in ("eval", "tasks") if isinstance(key.get(k), dict)})


def load_runs(root: str | Path, evaluation: str | None = None) -> Runs:
    """Every run under ``root``; ``evaluation`` picks which evaluation of each run (see the module)."""
    root = Path(root)
    run_dirs = sorted(p.parent for p in root.rglob("run.json"))
    if not run_dirs:
        raise FileNotFoundError(f"no runs (no run.json) under {root}")
    rows, episodes, configs = [], [], {}
    for run_dir in run_dirs:
        cfg_file = run_dir / "config.yaml"
        if not cfg_file.exists():
            rows.append({"run_dir": str(run_dir), "state": "broken", "error": "no config.yaml"})
            continue
        cfg = OmegaConf.to_container(OmegaConf.load(cfg_file), resolve=False)
        configs[str(run_dir)] = cfg
        try:
            ev = find_eval(run_dir, evaluation)
        except AppFileError as e:  # a damaged eval/index.json: the run is listed with the fix
            rows.append({"run_dir": str(run_dir), "state": "broken", "error": str(e),
                         "label": run_label(cfg)})
            continue
        state, error = _state(run_dir, ev, evaluation)
        row = {"run_dir": str(run_dir), "state": state, "error": error, "label": run_label(cfg),
               "eval_dir": str(ev) if ev else None}
        row.update(flatten(cfg))
        if ev is not None:
            row.update(_evaluated_settings(ev))
        rows.append(row)
        ep_file = ev / EPISODES if ev else None
        if state == "done" and ep_file is not None:
            ep = pd.read_csv(ep_file)
            missing = [c for c in EPISODE_COLUMNS if c not in ep.columns]
            if missing:
                raise ValueError(f"{ep_file} lacks columns {missing}")
            ep = ep.rename(columns={"seed": "episode_seed"})
            ep["run_dir"] = str(run_dir)
            episodes.append(ep)
    runs = pd.DataFrame(rows)
    empty = pd.DataFrame(columns=[*EPISODE_COLUMNS, "run_dir"])
    eps = pd.concat(episodes, ignore_index=True) if episodes else empty
    keep = ["run_dir", "label", "seed", "encoder.name", "policy.name", "ablation.name"]
    eps = eps.merge(runs[[c for c in keep if c in runs.columns]], on="run_dir", how="left")
    return Runs(runs=runs, episodes=eps, configs=configs)


# Keys that legitimately differ between the rows of one table (and seeds). Any other difference
# means runs of different experiments were mixed.
# train.pretrain_data: where runs before issue 14 named the pretraining mixture (now the pretrain_data node).
ROW_KEYS = ("variant", "seed", "ablation.", "policy.", "pretrain_data", "train.pretrain_data",
            "train.pretrain_steps")
SCALING_KEYS = (*ROW_KEYS, "encoder.")


def check_comparable(runs: pd.DataFrame, allowed: tuple[str, ...] = ROW_KEYS) -> None:
    """Refuse a table over runs whose configs differ outside the row-defining keys."""
    from otter_exp.runtime.rundir import VOLATILE_KEYS

    ignore = (
        "run_dir",
        "state",
        "error",
        "label",
        "eval_dir",
        *VOLATILE_KEYS,  # stage, device, paths, precision, workers: not what a run computes
        "eval.",
        # keys removed in issue 14 (never read): runs from before and after it stay comparable
        "extra",
        "train.num_workers",
        "encoder.gflops_per_image",
    )
    cols = [c for c in runs.columns if not c.startswith(allowed) and not c.startswith(ignore)]
    differing = [c for c in cols if runs[c].astype(str).nunique(dropna=False) > 1]
    if differing:
        raise ValueError(
            "runs of different configurations in one table; differing keys: " + ", ".join(sorted(differing))
        )

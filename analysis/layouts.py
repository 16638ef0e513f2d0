"""Which layouts does a policy fail on? Success split by what stands on the table with the target.

``episodes.csv`` records why each episode ended, not what the layout held. This rebuilds each
evaluated episode's layout from its suite, task and seed (an env reset, no policy) and records: a
distractor of the target's colour (then only shape tells them apart), one of its shape, a container of
its colour (a bowl or plate the colour word also names), the number of
distractors and the nearest one's distance. Split by the first, it shows how much of a row's failure is
selection by shape: on the default main job, 78% train success without a same-colour distractor
against 30% with one (docs/diagnosis.md, 1c).

    python -m analysis.layouts <run or folder of runs> [...] [--by same_colour] [--eval NAME]

writes ``layouts.csv`` next to each evaluation's ``episodes.csv`` (reused when present and complete)
and prints, per split and pooled over the runs given, success with a 95% interval for each value of
``--by``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

FACTS = ("same_colour", "same_shape", "same_colour_container", "same_colour_pair", "n_distractors",
         "nearest_distractor_m")
LAYOUTS = "layouts.csv"


class LayoutsError(RuntimeError):
    """A run or evaluation this analysis cannot rebuild: it names what is missing or changed."""


def layout_facts(env, task_index: int, seed: int, instruction: str | None = None) -> dict:
    """Reset ``env`` (a TabletopTaskEnv) to the episode and describe its layout; the target is the
    layout's first object. ``instruction``: the evaluated one, checked against the reset's."""
    obs = env.reset(task_index=int(task_index), episode_seed=int(seed))
    if instruction is not None and obs["instruction"] != instruction:
        raise LayoutsError(f"task {task_index} seed {seed}: the rebuilt instruction {obs['instruction']!r} "
                           f"is not the evaluated {instruction!r} (the world changed since the evaluation?)")
    objs = [(o.color, o.shape) for o in env.layout.objects]
    if not objs:
        raise LayoutsError(f"task {task_index} seed {seed}: the layout has no target object")
    xy = np.array([env.scene.object_pose(i)[0][:2] for i in range(len(objs))])  # (N, 2), target first
    (colour, shape), others = objs[0], objs[1:]
    dist = np.linalg.norm(xy[1:] - xy[0], axis=1) if others else np.array([])
    return {
        "same_colour": any(c == colour for c, _ in others),
        "same_shape": any(s == shape for _, s in others),
        # a bowl or plate of the target's colour (the world's containers take object colours too)
        "same_colour_container": any(c.color == colour for c in env.layout.containers),
        # "<target shape>~<shape of the nearest object of its colour>" ("none" without one): which shape
        # pairs the policy cannot tell apart when only shape selects (docs/diagnosis.md 1c)
        "same_colour_pair": _same_colour_pair(shape, colour, others, dist),
        "n_distractors": len(others),
        "nearest_distractor_m": round(float(dist.min()), 4) if len(dist) else math.nan,
    }


def _same_colour_pair(shape: str, colour: str, others: list, dist: np.ndarray) -> str:
    twins = [(d, s) for (c, s), d in zip(others, dist) if c == colour]
    return f"{shape}~{min(twins)[1]}" if twins else "none"


def episode_facts(eps: pd.DataFrame, cfg, task: str = "task_index") -> list[dict]:
    """layout_facts of every row of ``eps`` (columns suite, ``task``, seed, instruction), one env per
    suite built from ``cfg``: evaluated episodes (``task_index``) or recorded demos (``task_id``)."""
    from otter_exp.envs.episode import TabletopTaskEnv
    from otter_exp.factories import env_kwargs

    envs: dict = {}
    rows = []
    try:
        for r in eps.itertuples():
            if r.suite not in envs:
                envs[r.suite] = TabletopTaskEnv(r.suite, **env_kwargs(cfg))
            rows.append(layout_facts(envs[r.suite], getattr(r, task), r.seed, r.instruction))
    finally:
        for e in envs.values():
            e.close()
    return rows


def eval_layouts(eval_dir: Path, cfg) -> pd.DataFrame:
    """``episodes.csv`` of one evaluation with the FACTS columns joined; cached as ``layouts.csv``."""
    eps = pd.read_csv(eval_dir / "episodes.csv")
    cached = eval_dir / LAYOUTS
    if cached.exists():
        old = pd.read_csv(cached)
        same = len(old) == len(eps) and set(FACTS) <= set(old.columns) and all(
            (old[k].values == eps[k].values).all() for k in ("suite", "task_index", "seed"))
        if same:  # the facts depend on the episode's suite, task and seed alone
            return old
    rows = episode_facts(eps, cfg)
    out = pd.concat([eps, pd.DataFrame(rows, index=eps.index)], axis=1)
    out.to_csv(cached, index=False)
    return out


def run_layouts(run_dir: Path, evaluation: str | None = None) -> pd.DataFrame:
    """The layouts of one run's evaluation (the tables' choice: the newest finished, or ``evaluation``)."""
    from otter_exp.evaluation.results import find_eval

    ev = find_eval(run_dir, evaluation)
    if ev is None:
        raise LayoutsError(f"{run_dir} has no finished evaluation: run its evaluation (stage=eval) first")
    cfg_path = run_dir / "config.yaml"
    if not cfg_path.exists():
        raise LayoutsError(f"{run_dir} has no config.yaml: not a run directory")
    df = eval_layouts(ev, OmegaConf.load(cfg_path))
    return df.assign(run=run_dir.name)


def find_runs(paths: list[str]) -> list[Path]:
    """Run directories (holding run.json) among ``paths`` and directly below them."""
    runs = []
    for p in map(Path, paths):
        if (p / "run.json").exists():
            runs.append(p)
        else:
            runs += sorted(q.parent for q in p.glob("*/run.json"))
    if not runs:
        raise LayoutsError(f"no run directories (run.json) in {', '.join(paths)}")
    return runs


def split_success(df: pd.DataFrame, by: str = "same_colour") -> pd.DataFrame:
    """Success per split and value of ``by``: episodes, successes, share and its 95% normal interval."""
    if by not in df.columns:
        raise LayoutsError(f"no column {by!r}; one of {', '.join(FACTS)} or an episodes.csv column")
    g = df.groupby(["split", by], observed=True).success.agg(["size", "sum"])
    g = g.rename(columns={"size": "n", "sum": "successes"})
    p = g.successes / g.n
    half = 1.96 * np.sqrt(p * (1 - p) / g.n)
    return g.assign(success=p, lo=(p - half).clip(lower=0), hi=(p + half).clip(upper=1)).reset_index()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("paths", nargs="+", help="run directories or folders of runs")
    ap.add_argument("--by", default="same_colour", help=f"split by this column ({', '.join(FACTS)}, ...)")
    ap.add_argument("--eval", default=None, dest="evaluation", help="which evaluation of each run")
    a = ap.parse_args(argv)
    df = pd.concat([run_layouts(r, a.evaluation) for r in find_runs(a.paths)], ignore_index=True)
    if a.by == "nearest_distractor_m":
        df = df.assign(nearest_distractor_m=pd.cut(df.nearest_distractor_m, [0, 0.09, 0.12, 0.2, 1.0]))
    t = split_success(df, a.by)
    print(f"{df.run.nunique()} run(s), {len(df)} episodes")
    print(t.to_string(index=False, float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()

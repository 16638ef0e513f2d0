"""Aggregates of evaluated episodes: mean, standard error and a 95% interval per task and per split.

The standard error is the sample standard deviation (ddof=1) over sqrt(n), NaN for a single episode;
the interval is mean +- 1.96 standard errors, clipped to the metric's [0, 1] range.
"""

from __future__ import annotations

import math

import pandas as pd

EPISODE_COLUMNS = ("split", "suite", "task", "task_index", "episode", "seed", "instruction", "score",
                   "success", "length", "wall_s")
METRICS = ("success", "score")


def mean_interval(values: pd.Series) -> dict[str, float]:
    x = values.astype(float)
    n = int(x.count())
    mean = float(x.mean()) if n else float("nan")
    se = float(x.std(ddof=1)) / math.sqrt(n) if n > 1 else float("nan")
    lo = max(0.0, mean - 1.96 * se) if n > 1 else float("nan")
    hi = min(1.0, mean + 1.96 * se) if n > 1 else float("nan")
    return {"mean": mean, "stderr": se, "ci95_low": lo, "ci95_high": hi}


def summarize(episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per (split, task) and one per split (task = "ALL"), with ``<metric>_<stat>`` columns."""
    missing = [c for c in ("split", "task", *METRICS, "length") if c not in episodes.columns]
    if missing:
        raise ValueError(f"episode table lacks columns {missing}")
    rows = []
    groups = [(("split", "task"), False), (("split",), True)]
    for keys, whole_split in groups:
        for key, g in episodes.groupby(list(keys), sort=True):
            key = key if isinstance(key, tuple) else (key,)
            row = dict(zip(keys, key))
            if whole_split:
                row["task"] = "ALL"
            row["level"] = "split" if whole_split else "task"
            row["n"] = len(g)
            for m in METRICS:
                row.update({f"{m}_{k}": v for k, v in mean_interval(g[m]).items()})
            row["length_mean"] = float(g["length"].mean())
            rows.append(row)
    cols = ["split", "task", "level", "n", *[f"{m}_{k}" for m in METRICS
                                              for k in ("mean", "stderr", "ci95_low", "ci95_high")],
            "length_mean"]
    return pd.DataFrame(rows, columns=cols)


def format_table(summary: pd.DataFrame) -> str:
    """The printed results: success (and score) mean +- standard error per split."""
    s = summary[summary["level"] == "split"]
    lines = [f"{'split':<10} {'episodes':>8}  {'success':>16}  {'score':>16}"]
    for _, r in s.iterrows():
        cells = [_pm(r[f"{m}_mean"], r[f"{m}_stderr"]) for m in ("success", "score")]
        lines.append(f"{r['split']:<10} {int(r['n']):>8}  {cells[0]:>16}  {cells[1]:>16}")
    return "\n".join(lines)


def _pm(mean: float, se: float) -> str:
    return f"{100 * mean:.1f}%" + ("" if math.isnan(se) else f" ± {100 * se:.1f}%")

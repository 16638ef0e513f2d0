"""Aggregates of evaluated episodes: mean, standard error and a 95% interval per task and per split.

The standard error is the sample standard deviation (ddof=1) over sqrt(n), NaN for a single episode;
the interval is mean +- 1.96 standard errors, clipped to the metric's [0, 1] range.

Why episodes failed: each row also holds the share of every end reason (``reason_<name>`` columns,
names of ``REASONS`` with spaces as underscores; they sum to 1 where the world reports reasons), the
share of episodes that lifted the target (``lifted_mean``) and the mean xy distance (m) of the first
grasp to the target over the episodes that closed the gripper (``grasp_xy_mean``, ``grasp_n`` of them).
"""

from __future__ import annotations

import math

import pandas as pd

EPISODE_COLUMNS = ("split", "suite", "task", "task_index", "episode", "seed", "instruction", "score",
                   "success", "length", "wall_s", "end_reason", "lifted", "lift_step", "grasp_xy")
METRICS = ("success", "score")
# The world's end reasons (envs.scoring.END_REASONS; repeated here so that analysis needs no simulator).
REASONS = ("success", "never lifted", "lifted and dropped", "wrong object", "time limit after lift",
           "disturbed", "time limit", "physics failure")


def reason_column(reason: str) -> str:
    return "reason_" + reason.replace(" ", "_")


def failure_stats(g: pd.DataFrame) -> dict[str, float]:
    """Shares of each end reason, the lifted share and the mean first-grasp xy distance of ``g``;
    NaN where the episodes carry no such column (tables from before these columns existed)."""
    out: dict[str, float] = {}
    has = "end_reason" in g.columns
    reasons = g["end_reason"].astype(str) if has else None
    for r in REASONS:
        out[reason_column(r)] = float((reasons == r).mean()) if has and len(g) else float("nan")
    out["lifted_mean"] = float(g["lifted"].astype(str).str.lower().eq("true").mean()) \
        if "lifted" in g.columns and len(g) else float("nan")
    xy = pd.to_numeric(g["grasp_xy"], errors="coerce") if "grasp_xy" in g.columns else pd.Series(dtype=float)
    out["grasp_xy_mean"] = float(xy.mean()) if xy.count() else float("nan")
    out["grasp_n"] = int(xy.count())
    return out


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
            row.update(failure_stats(g))
            rows.append(row)
    cols = ["split", "task", "level", "n", *[f"{m}_{k}" for m in METRICS
                                              for k in ("mean", "stderr", "ci95_low", "ci95_high")],
            "length_mean", *[reason_column(r) for r in REASONS], "lifted_mean", "grasp_xy_mean", "grasp_n"]
    return pd.DataFrame(rows, columns=cols)


def format_table(summary: pd.DataFrame) -> str:
    """The printed results: success (and score) mean +- standard error per split."""
    s = summary[summary["level"] == "split"]
    lines = [f"{'split':<10} {'episodes':>8}  {'success':>16}  {'score':>16}"]
    for _, r in s.iterrows():
        cells = [_pm(r[f"{m}_mean"], r[f"{m}_stderr"]) for m in ("success", "score")]
        lines.append(f"{r['split']:<10} {int(r['n']):>8}  {cells[0]:>16}  {cells[1]:>16}")
    for _, r in s.iterrows():
        lines.append(f"{r['split']}: " + format_reasons(r))
    return "\n".join(lines)


def format_reasons(r) -> str:
    """One summary row's end reasons (non-zero shares), lifted share and first-grasp distance."""
    parts = [f"{rs} {100 * r[reason_column(rs)]:.0f}%" for rs in REASONS
             if reason_column(rs) in r and not math.isnan(r[reason_column(rs)]) and r[reason_column(rs)] > 0]
    if not parts:
        return "end reasons not recorded"
    grasp = r.get("grasp_xy_mean", float("nan"))
    xy = "-" if math.isnan(grasp) else f"{100 * grasp:.1f} cm"
    return (", ".join(parts) + f"; lifted {100 * r['lifted_mean']:.0f}%; first grasp {xy} from the target "
            f"(xy, {int(r['grasp_n'])} episodes closed the gripper)")


def _pm(mean: float, se: float) -> str:
    return f"{100 * mean:.1f}%" + ("" if math.isnan(se) else f" ± {100 * se:.1f}%")

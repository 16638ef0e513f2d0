"""Means with standard errors and 95% intervals, pooled over trials and seeds (the paper's convention)."""

from __future__ import annotations

import math

import pandas as pd


def mean_stderr(values: pd.Series) -> dict:
    x = values.astype(float)
    n = int(x.count())
    mean = float(x.mean()) if n else float("nan")
    stderr = float(x.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    half = 1.96 * stderr if n > 1 else float("nan")
    return {"mean": mean, "stderr": stderr, "ci_low": mean - half, "ci_high": mean + half, "n": n}


def aggregate(episodes: pd.DataFrame, by: list[str], metric: str) -> pd.DataFrame:
    rows = []
    for key, group in episodes.groupby(by, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        rows.append({**dict(zip(by, key)), **mean_stderr(group[metric])})
    return pd.DataFrame(rows)


def fmt_pct(mean: float, stderr: float, digits: int = 1) -> str:
    """``"87.5% ± 12.5%"``: the mean and its standard error in percent, rounded alike (``digits``
    decimals each), so that neither reads more precise than the other."""
    if math.isnan(mean):
        return "-"
    if math.isnan(stderr):
        return f"{100 * mean:.{digits}f}%"
    return f"{100 * mean:.{digits}f}% ± {100 * stderr:.{digits}f}%"

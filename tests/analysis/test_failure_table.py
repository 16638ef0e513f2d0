"""Why episodes ended, per table row and in a run's own summary."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from analysis import tables
from otter_exp.evaluation.metrics import format_table, reason_column, summarize
from tests.analysis.test_tables import fake_run


def _with_reasons(run_dir, reasons, grasp):
    f = run_dir / "eval" / "episodes.csv"
    eps = pd.read_csv(f)
    eps["end_reason"] = reasons
    eps["lifted"] = [r not in ("never lifted", "wrong object") for r in reasons]
    eps["lift_step"] = [12 if lifted else -1 for lifted in eps["lifted"]]
    eps["grasp_xy"] = grasp
    eps.to_csv(f, index=False)


def test_table_shows_reason_shares_and_first_grasp_distance(compose, tmp_path):
    a = fake_run(compose, tmp_path, ["variant=otter", "seed=0"], {"train": [1, 0, 0, 0]})
    _with_reasons(a, ["success", "never lifted", "never lifted", "wrong object"], [0.004, 0.05, None, 0.03])
    b = fake_run(compose, tmp_path, ["ablation=oracle_state", "seed=0"], {"train": [1, 1, 1, 0]})
    _with_reasons(b, ["success"] * 3 + ["time limit after lift"], [0.002] * 4)
    out = tables.main([str(tmp_path), "--metric", "success"])
    md = (out / "table.md").read_text()
    assert "Why episodes ended" in md and "| OTTER | 4 | 25% | 50% | 25% | 0% | 25% | 2.8 |" in md
    failures = pd.read_csv(out / "failures.csv", index_col=0)
    otter = failures.loc["OTTER"]
    assert (otter["success"], otter["never lifted"], otter["wrong object"]) == ("25%", "50%", "25%")
    assert otter["first grasp xy (cm)"] == pytest.approx(2.8)  # mean over the 3 that closed the gripper
    assert failures.loc["Oracle state (upper bound)", "time limit after lift"] == "25%"
    assert failures.loc["Oracle state (upper bound)", "lifted"] == "100%"


def test_run_summary_has_reason_shares_that_sum_to_one():
    eps = pd.DataFrame({
        "split": ["train"] * 4, "task": ["a", "a", "b", "b"], "score": [1, 0, 0.5, 0],
        "success": [True, False, False, False], "length": [30, 200, 200, 5],
        "end_reason": ["success", "never lifted", "lifted and dropped", "physics failure"],
        "lifted": [True, False, True, False], "lift_step": [10, -1, 20, -1],
        "grasp_xy": [0.01, float("nan"), 0.03, float("nan")],
    })
    s = summarize(eps)
    split = s[s["level"] == "split"].iloc[0]
    assert split[reason_column("never lifted")] == 0.25 and split[reason_column("physics failure")] == 0.25
    assert sum(split[c] for c in s.columns if c.startswith("reason_")) == pytest.approx(1.0)
    assert split["grasp_xy_mean"] == pytest.approx(0.02) and split["grasp_n"] == 2
    assert split["lifted_mean"] == 0.5
    task_b = s[(s["level"] == "task") & (s["task"] == "b")].iloc[0]
    assert task_b[reason_column("lifted and dropped")] == 0.5
    text = format_table(s)
    assert "never lifted 25%" in text and "first grasp 2.0 cm" in text
    old = summarize(eps.drop(columns=["end_reason", "lifted", "lift_step", "grasp_xy"]))
    assert math.isnan(old[reason_column("success")].iloc[0])
    assert "end reasons not recorded" in format_table(old)

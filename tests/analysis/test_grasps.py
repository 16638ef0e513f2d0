"""analysis.grasps: naming what a first grasp went for, and replaying a real run's episodes."""

import json

import numpy as np
import pandas as pd
import pytest

from analysis import grasps

OBJECTS = [(np.array([0.0, 0.0]), "red", "cube"),       # the target
           (np.array([0.10, 0.0]), "red", "cylinder"),  # same colour
           (np.array([0.0, 0.10]), "blue", "cube"),     # same shape
           (np.array([-0.10, 0.0]), "green", "star")]
CONTAINERS = [np.array([0.0, -0.15])]


@pytest.mark.parametrize("xy, cat", [((0.005, 0.0), "target"), ((0.095, 0.0), "same_colour"),
                                     ((0.0, 0.09), "same_shape"), ((-0.11, 0.01), "other_object"),
                                     ((0.0, -0.14), "container"), ((0.05, 0.05), "nothing")])
def test_the_nearest_thing_names_the_grasp(xy, cat):
    got, d = grasps.classify(np.array(xy), OBJECTS, CONTAINERS, near=0.04)
    assert got == cat and d >= 0
    if cat == "nothing":
        assert d > 0.04


def test_a_layout_without_objects_is_refused():
    with pytest.raises(ValueError, match="no target"):
        grasps.classify(np.zeros(2), [], CONTAINERS, near=0.04)


def test_summary_shares_sum_to_one_per_group():
    df = pd.DataFrame({"success": [True, False, False, False],
                       "category": ["target", "same_colour", "nothing", "nothing"],
                       "target_m": [0.003, 0.1, 0.08, np.nan], "grasp_xy_eval": [0.003, 0.1, 0.2, np.nan]})
    s = grasps.summarise(df)
    assert s["failed"]["n"] == 3 and s["failed"]["nothing"] == pytest.approx(2 / 3)
    for g in ("all", "failed"):
        assert sum(v for k, v in s[g].items() if k != "n") == pytest.approx(1.0)
    assert s["replay_matches_eval"] == pytest.approx(2 / 3)


def test_run_without_evaluation_names_the_stage(tmp_path):
    with pytest.raises(grasps.GraspsError, match="stage=eval"):
        grasps.eval_episodes(tmp_path)


def test_replays_a_real_run_and_agrees_with_its_evaluation(tiny_run):
    root, _, _ = tiny_run
    run = root / "run"
    grasps.main([str(run), "--split", "all", "--max", "2"])
    df = pd.read_csv(run / "grasps" / "grasps-all.csv")
    assert len(df) == 2
    assert set(df.category) <= set(grasps.CATEGORIES) | {"never_closed"}
    summary = json.loads((run / "grasps" / "summary-all.json").read_text())
    # The replay is the evaluated episode itself: where both closed, the grasp distances agree.
    if not np.isnan(summary["replay_matches_eval"]):
        assert summary["replay_matches_eval"] == 1.0

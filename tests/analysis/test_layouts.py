"""analysis.layouts: each evaluated episode's layout rebuilt from its seed, and success split by it."""

import shutil

import numpy as np
import pandas as pd
import pytest

from analysis import layouts


def test_split_success_counts_and_bounds_each_cell():
    df = pd.DataFrame({"split": ["train"] * 6, "same_colour": [True, True, False, False, False, False],
                       "success": [True, False, True, True, True, False]})
    t = layouts.split_success(df).set_index("same_colour")
    assert t.loc[True, "n"] == 2 and t.loc[True, "successes"] == 1 and t.loc[True, "success"] == 0.5
    assert t.loc[False, "success"] == pytest.approx(0.75)
    assert (t.lo <= t.success).all() and (t.success <= t.hi).all() and (t.lo >= 0).all() and (t.hi <= 1).all()
    with pytest.raises(layouts.LayoutsError, match="no column 'colour'"):
        layouts.split_success(df, "colour")


def test_same_colour_pair_names_the_nearest_twin():
    others = [("red", "sphere"), ("blue", "cube"), ("red", "block")]
    assert layouts._same_colour_pair("cube", "red", others, np.array([0.2, 0.05, 0.1])) == "cube~block"
    assert layouts._same_colour_pair("cube", "red", others, np.array([0.05, 0.2, 0.1])) == "cube~sphere"
    assert layouts._same_colour_pair("cube", "green", others, np.array([0.1, 0.1, 0.1])) == "none"


def test_rebuilds_a_real_runs_layouts_and_caches_them(tiny_run):
    from omegaconf import OmegaConf

    from otter_exp.envs.episode import TabletopTaskEnv
    from otter_exp.factories import env_kwargs

    root, _, _ = tiny_run
    run = root / "run"
    df = layouts.run_layouts(run)
    eps = pd.read_csv(next(run.glob("eval/*/episodes.csv")))
    assert len(df) == len(eps) and set(layouts.FACTS) <= set(df.columns)
    assert (df.n_distractors >= 0).all()
    # The facts are the layout's own: one episode rebuilt by hand.
    row = df.iloc[0]
    env = TabletopTaskEnv(row.suite, **env_kwargs(OmegaConf.load(run / "config.yaml")))
    try:
        env.reset(task_index=int(row.task_index), episode_seed=int(row.seed))
        objs = [(o.color, o.shape) for o in env.layout.objects]
        containers = [c.color for c in env.layout.containers]
    finally:
        env.close()
    assert bool(row.same_colour) == any(c == objs[0][0] for c, _ in objs[1:])
    assert bool(row.same_shape) == any(s == objs[0][1] for _, s in objs[1:])
    assert row.n_distractors == len(objs) - 1
    assert bool(row.same_colour_container) == (objs[0][0] in containers)
    twins = [s for c, s in objs[1:] if c == objs[0][0]]
    if twins:
        target, twin = row.same_colour_pair.split("~")
        assert target == objs[0][1] and twin in twins
    else:
        assert row.same_colour_pair == "none"
    cached = next(run.glob("eval/*/layouts.csv"))
    assert pd.read_csv(cached).drop(columns=list(layouts.FACTS)).equals(eps)
    marked = pd.read_csv(cached).assign(n_distractors=99)  # a complete cache is read back, not rebuilt
    marked.to_csv(cached, index=False)
    assert (layouts.run_layouts(run).n_distractors == 99).all()
    # a cache written before a fact existed is rebuilt
    marked.drop(columns=["same_colour_container"]).to_csv(cached, index=False)
    assert (layouts.run_layouts(run).n_distractors < 99).all()
    cached.unlink()


def test_a_changed_world_or_a_missing_evaluation_is_named(tiny_run, tmp_path):
    root, _, _ = tiny_run
    copy = tmp_path / "run"
    shutil.copytree(root / "run", copy, ignore=shutil.ignore_patterns("checkpoints"))
    for f in copy.glob("eval/*/layouts.csv"):
        f.unlink()
    eps_file = next(copy.glob("eval/*/episodes.csv"))
    eps = pd.read_csv(eps_file)
    eps.loc[0, "instruction"] = "juggle the moon"
    eps.to_csv(eps_file, index=False)
    with pytest.raises(layouts.LayoutsError, match="world changed"):
        layouts.run_layouts(copy)
    shutil.rmtree(copy / "eval")
    with pytest.raises(layouts.LayoutsError, match="stage=eval"):
        layouts.run_layouts(copy)
    with pytest.raises(layouts.LayoutsError, match="no run directories"):
        layouts.find_runs([str(tmp_path / "nowhere")])

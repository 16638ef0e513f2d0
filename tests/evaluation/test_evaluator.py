import itertools
import logging

import pandas as pd
import pytest
import torch
from PIL import Image

from otter_exp.envpool import EnvPool, PartialSteps
from otter_exp.evaluation.evaluator import evaluate, plan_episodes
from otter_exp.evaluation.metrics import EPISODE_COLUMNS, format_table, summarize
from tests.evaluation.fake_env import FakeTaskEnv, make_fake_batched
from tests.training.fakes import FakeEncoder, FakePolicy

SUMMARY_COLUMNS = {"split", "task", "level", "n", "success_mean", "success_stderr", "success_ci95_low",
                   "success_ci95_high", "score_mean", "score_stderr", "length_mean"}


def _run(tmp_path, plan, make_env=None, key=None, num_envs=3, policy=None):
    torch.manual_seed(0)
    pol = policy or FakePolicy(FakeEncoder(), ["primary", "wrist"], exec_horizon=2)
    built = []

    def make(suite, n):
        env = (make_env or make_fake_batched)(n)
        built.append(env)
        return env

    eps, summ = evaluate(pol, plan, make_env=make, out_dir=tmp_path / "eval", eval_key=key or {"k": 1},
                         num_envs=num_envs, cameras=["primary", "wrist"], max_steps=8,
                         device=torch.device("cpu"), show_progress=False)
    return eps, summ, built


class PooledFake(PartialSteps, FakeTaskEnv):
    """The fake world as the pool holds the real one (``envpool.PooledEnv``)."""


def _fake_pool(n):
    """The fake world in TorchRL's threaded env pool, as the pipeline builds the real one."""
    return EnvPool([PooledFake for _ in range(n)])


def test_the_threaded_env_pool_gives_the_serial_envs_episodes_and_steps_only_running_envs(tmp_path):
    plan = plan_episodes({"train": [("suiteA", 3)], "unseen": [("suiteB", 2)]}, episodes_per_task=2, seed=3,
                         videos_per_task=1)
    before = FakeTaskEnv.total_steps
    serial, summ1, _ = _run(tmp_path / "serial", plan, num_envs=4)
    serial_steps = FakeTaskEnv.total_steps - before
    pool, summ2, built = _run(tmp_path / "pool", plan, num_envs=4, make_env=_fake_pool)
    assert FakeTaskEnv.total_steps - before == 2 * serial_steps  # partial steps through the pool too
    cols = [c for c in serial.columns if c != "wall_s"]
    pd.testing.assert_frame_equal(serial[cols].reset_index(drop=True), pool[cols].reset_index(drop=True))
    pd.testing.assert_frame_equal(summ1, summ2)
    assert [env.batch_size[0] for env in built] == [4, 4] and all(env.is_closed for env in built)
    assert all(sub.is_closed for env in built for sub in env.envs)  # the pool closes its envs too
    videos = sorted(p.name for p in (tmp_path / "pool" / "eval" / "videos").glob("*.gif"))
    assert videos == sorted(p.name for p in (tmp_path / "serial" / "eval" / "videos").glob("*.gif"))
    assert len(videos) == 5


def test_an_env_that_fails_is_reported_and_what_was_made_is_closed(tmp_path):
    plan = plan_episodes({"train": [("suiteA", 2)], "unseen": [("suiteB", 2)]}, episodes_per_task=1, seed=0,
                         videos_per_task=0)
    made, calls = [], itertools.count()

    def second_fails(n):
        if next(calls) == 1:
            raise RuntimeError("no GL context")
        made.append(make_fake_batched(n))
        return made[-1]

    with pytest.raises(RuntimeError, match="no GL context"):
        _run(tmp_path / "x", plan, make_env=second_fails, num_envs=2)
    assert len(made) == 1 and made[0].is_closed
    with pytest.raises(ValueError, match="the policy is on cpu, the evaluation runs on meta"):
        evaluate(FakePolicy(FakeEncoder(), ["primary", "wrist"]), plan, make_env=second_fails,
                 out_dir=tmp_path / "y", eval_key={}, num_envs=2, cameras=["primary", "wrist"], max_steps=8,
                 device=torch.device("meta"), show_progress=False)


def test_batched_rollouts_write_episode_and_summary_csvs(tmp_path):
    plan = plan_episodes({"train": [("suiteA", 2)], "unseen": [("suiteB", 3)]}, episodes_per_task=2, seed=0,
                         videos_per_task=1)
    assert len(plan) == 10 and len({s.seed for s in plan}) == 10
    before = FakeTaskEnv.total_steps
    eps, summ, _ = _run(tmp_path, plan)
    # Partial steps: sub-envs whose episode ended are not stepped (nor rendered) any more. suiteA's
    # 4 episodes run as a wave of 3 and a wave padded to 3 with two copies of its last episode.
    pad = 2 * eps["length"].iloc[3]
    assert FakeTaskEnv.total_steps - before == eps["length"].sum() + pad
    on_disk = pd.read_csv(tmp_path / "eval" / "episodes.csv")
    assert list(on_disk.columns) == list(EPISODE_COLUMNS) and len(on_disk) == 10
    # The fake world: even tasks succeed at step 2 + seed % 4, odd tasks run to the time limit.
    for _, r in on_disk.iterrows():
        if r["task_index"] % 2 == 0:
            assert r["success"] and r["length"] == 2 + r["seed"] % 4
        else:
            assert not r["success"] and r["length"] == 8
        assert r["instruction"] == f"do task {r['task_index']}" and r["wall_s"] >= 0
    s = pd.read_csv(tmp_path / "eval" / "summary.csv")
    assert SUMMARY_COLUMNS <= set(s.columns)
    split = s[s["level"] == "split"].set_index("split")
    assert split.loc["train", "success_mean"] == pytest.approx(0.5)
    assert split.loc["unseen", "success_mean"] == pytest.approx(4 / 6)
    assert split.loc["unseen", "n"] == 6
    gifs = sorted(p.name for p in (tmp_path / "eval" / "videos").glob("*.gif"))
    assert len(gifs) == 5 and all("ep0" in g for g in gifs)
    with Image.open(tmp_path / "eval" / "videos" / gifs[0]) as im:
        assert im.size == (16, 8) and im.n_frames >= 2  # two cameras side by side
    assert "train" in format_table(summ) and "±" in format_table(summ)


def test_crashed_evaluation_resumes_with_the_missing_episodes(tmp_path):
    plan = plan_episodes({"train": [("suiteA", 4)]}, episodes_per_task=2, seed=1, videos_per_task=0)
    calls = {"n": 0}

    def dying(n):
        calls["n"] += 1
        env = make_fake_batched(n)
        if calls["n"] == 1:
            real = env.rollout

            def rollout(*a, **k):
                rollout.waves = getattr(rollout, "waves", 0) + 1
                if rollout.waves == 2:
                    raise RuntimeError("renderer died")
                return real(*a, **k)

            env.rollout = rollout
        return env

    with pytest.raises(RuntimeError, match="renderer died"):
        _run(tmp_path, plan, make_env=dying)
    partial = pd.read_csv(tmp_path / "eval" / "episodes.partial.csv")
    assert len(partial) == 3 and not (tmp_path / "eval" / "episodes.csv").exists()
    eps, _, built = _run(tmp_path, plan, make_env=dying)
    assert len(eps) == 8 and eps[["task_index", "episode"]].drop_duplicates().shape[0] == 8
    # Another key (e.g. a new checkpoint) throws the partial results away.
    eps2, _, _ = _run(tmp_path, plan, key={"k": 2})
    assert len(eps2) == 8


@pytest.mark.parametrize("damage", ["torn_line", "torn_header", "broken_key"])
def test_torn_partial_file_is_cut_back_and_the_evaluation_resumes(tmp_path, damage, caplog):
    """A kill while a wave was appended leaves a torn last line: it is dropped (its episode runs again)
    and the result equals an uninterrupted evaluation's; an unreadable key file starts over."""
    plan = plan_episodes({"train": [("suiteA", 4)]}, episodes_per_task=2, seed=1, videos_per_task=0)
    ref, _, _ = _run(tmp_path / "ref", plan)
    out = tmp_path / "run" / "eval"
    out.mkdir(parents=True)
    (out / "eval_key.json").write_text('{"k": 1}' if damage != "broken_key" else '{"k": 1')
    text = (tmp_path / "ref" / "eval" / "episodes.csv").read_text()
    lines = text.splitlines(keepends=True)
    torn = lines[0][:7] if damage == "torn_header" else "".join(lines[:3]) + lines[3][: len(lines[3]) // 2]
    (out / "episodes.partial.csv").write_text(torn)
    torch.manual_seed(0)  # the policy _run made
    with caplog.at_level(logging.INFO):
        eps, _ = evaluate(FakePolicy(FakeEncoder(), ["primary", "wrist"], exec_horizon=2), plan,
                          make_env=lambda suite, n: make_fake_batched(n), out_dir=out,
                          eval_key={"k": 1}, num_envs=3, cameras=["primary", "wrist"], max_steps=8,
                          device=torch.device("cpu"), show_progress=False)
    pd.testing.assert_frame_equal(eps.reset_index(drop=True).drop(columns="wall_s"),
                                  ref.reset_index(drop=True).drop(columns="wall_s"))
    log = caplog.text
    if damage == "torn_line":
        assert "dropped the torn last line" in log and "2 of 8 episodes already done" in log
    elif damage == "broken_key":
        assert "eval_key.json is damaged" in log and "resuming" not in log


def test_summary_statistics():
    df = pd.DataFrame({"split": ["train"] * 4, "task": ["a", "a", "b", "b"], "score": [1, 0.5, 0, 1],
                       "success": [True, False, False, True], "length": [3, 4, 5, 6]})
    s = summarize(df)
    whole = s[s["level"] == "split"].iloc[0]
    assert whole["success_mean"] == 0.5 and whole["success_stderr"] == pytest.approx(0.5 / 2 * (4 / 3) ** 0.5)
    assert whole["success_ci95_low"] >= 0 and whole["success_ci95_high"] <= 1
    with pytest.raises(ValueError, match="lacks columns"):
        summarize(df.drop(columns="success"))


def test_sigterm_ends_the_evaluation_after_its_wave_and_a_rerun_resumes(tmp_path):
    """SIGTERM (cluster preemption) keeps the finished wave, raises EvalPreempted; the rerun only
    rolls out the episodes still missing."""
    import os
    import signal

    from otter_exp.evaluation.evaluator import EvalPreempted
    from otter_exp.runtime.preempt import Preempted

    plan = plan_episodes({"train": [("suiteA", 3)]}, episodes_per_task=2, seed=1, videos_per_task=0)
    waves = {"n": 0}

    def terminated(n):
        env = make_fake_batched(n)
        real = env.rollout

        def rollout(*a, **k):
            waves["n"] += 1
            if waves["n"] == 1:
                os.kill(os.getpid(), signal.SIGTERM)  # arrives mid-wave
            return real(*a, **k)

        env.rollout = rollout
        return env

    previous = signal.getsignal(signal.SIGTERM)
    with pytest.raises(EvalPreempted, match="after 3 of 6 episodes") as err:
        _run(tmp_path, plan, make_env=terminated)
    assert isinstance(err.value, Preempted) and signal.getsignal(signal.SIGTERM) == previous
    assert len(pd.read_csv(tmp_path / "eval" / "episodes.partial.csv")) == 3
    eps, _, _ = _run(tmp_path, plan, make_env=terminated)
    assert len(eps) == 6 and waves["n"] == 2  # one more wave: the three missing episodes

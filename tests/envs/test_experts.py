"""Experts succeed on a few seeds per primitive; scoring follows the paper's appendix."""

import numpy as np
import pytest

from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.envs.layouts import WORKSPACE, footprint, sample_layout
from otter_exp.envs.tasks import get_suite


def _run_expert(env, task_index, seed):
    env.reset(task_index=task_index, episode_seed=seed)
    while True:
        r = env.step(env.expert_action()[0])
        if r.terminated or r.truncated:
            return r


@pytest.mark.parametrize(
    "suite", ["pnp_train", "pnp_unseen", "poke_unseen", "pour_train", "drawer_train", "drawer_unseen"]
)
def test_expert_succeeds_on_a_few_seeds(suite):
    env = TabletopTaskEnv(suite, max_steps=120, render=False)
    for i in range(3):
        r = _run_expert(env, i % len(env.suite), 1000 + i)
        assert r.success and r.score == 1.0, (env.task.name, r.reason, env.steps)


def test_layouts_are_deterministic_and_placeable():
    task = get_suite("pnp_unseen").task(3)
    a, b = sample_layout(task, 11), sample_layout(task, 11)
    assert a == b
    assert sample_layout(task, 12) != a
    (x0, x1), (y0, y1) = WORKSPACE
    for seed in range(20):
        lay = sample_layout(task, seed)
        assert lay.objects[0].color == task.target[0] and lay.objects[0].shape == task.target[1]
        assert 2 <= len(lay.objects) - 1 <= 3
        for i, o in enumerate(lay.objects):
            assert x0 <= o.xy[0] <= x1 and y0 <= o.xy[1] <= y1
            for p in lay.objects[i + 1 :]:
                assert np.hypot(o.xy[0] - p.xy[0], o.xy[1] - p.xy[1]) > footprint(o) + footprint(p)


def test_pnp_scores_half_for_a_pick_and_zero_for_a_distractor():
    env = TabletopTaskEnv("pnp_train", render=False)
    env.reset(task_index=0, episode_seed=3)
    scene, scorer = env.scene, env.scorer
    # Lift the target next to the gripper by hand: picked, not placed.
    slot = scene.object_slots[0]
    q = slot["qadr"]
    scene.data.qpos[q : q + 3] = scene.gripper_pos() - [0, 0, 0.02]
    scene.step(1)
    assert scorer.update().score == 0.5 and not scorer.status.done
    env.reset(task_index=0, episode_seed=3)
    slot = env.scene.object_slots[1]
    q = slot["qadr"]
    env.scene.data.qpos[q : q + 3] = env.scene.gripper_pos() - [0, 0, 0.02]
    env.scene.step(1)
    st = env.scorer.update()
    assert st.score == 0.0 and st.done and "distractor" in st.reason


def test_divergence_fails_the_episode_without_raising():
    env = TabletopTaskEnv("poke_train", image_size=16)
    env.reset(task_index=0, episode_seed=0)
    r = env.step(np.full(10, np.nan))
    assert r.terminated and r.score == 0.0 and not r.success and "non-finite" in r.reason
    env.scene.data.qvel[:] = 1e30  # blow the physics up
    env.reset(task_index=0, episode_seed=1)
    env.scene.data.qacc_warmstart[:] = np.nan
    env.scene.data.qpos[env.scene.object_slots[0]["qadr"]] = np.nan
    r = env.step(env.expert_action()[0])
    assert r.terminated and not r.success and r.reason
    assert r.obs["pixels"]["primary"].shape == (16, 16, 3)

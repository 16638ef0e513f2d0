"""Why an episode ended, on the real world: one scripted scenario per end reason, the first lift and the
first grasp's xy distance, and the privileged state the oracle row reads."""

import math

import numpy as np
import pytest
import torch

from otter_exp import geometry
from otter_exp.envs import catalog
from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.envs.scene import gripper_rotation
from otter_exp.envs.scoring import END_REASONS
from otter_exp.envs.state import STATE_DIM, folded_yaw, privileged_state, yaw_of_quat


def _env(suite="pnp_train", max_steps=60):
    return TabletopTaskEnv(suite, image_size=16, max_steps=max_steps, render=False)


def _to(env, pos, grip, rot=None):
    """One step towards the absolute pose (pos, rot) with gripper command grip."""
    ee = env.scene.gripper_pose10().astype(np.float64)
    rot = geometry.rot6d_to_matrix(ee[3:9]) if rot is None else rot
    target = np.concatenate([pos, geometry.matrix_to_rot6d(rot), [grip]])
    return env.step(geometry.delta_action(ee, target))


def _hold(env, grip):
    """Stay where the gripper is, with this gripper command, until the episode ends."""
    while True:
        r = _to(env, env.scene.gripper_pos(), grip)
        if r.terminated or r.truncated:
            return r


def _expert_until(env, done):
    """Follow the expert until ``done(env)`` (or the episode ends)."""
    while not done(env):
        a, _ = env.expert_action()
        r = env.step(a)
        if r.terminated or r.truncated:
            return r
    return None


def test_expert_success_records_the_lift_and_a_centred_grasp():
    env = _env()
    env.reset(0, 11)
    r = _expert_until(env, lambda e: False)
    assert r.success and env.end_reason == "success"
    assert 0 < env.scorer.lift_step < env.steps
    assert env.scorer.grasp_xy < 0.01  # the expert closes centred over the object


def test_never_lifted_and_time_limit_without_a_grasp():
    env = _env(max_steps=8)
    env.reset(1, 3)
    r = _hold(env, 0.0)
    assert r.truncated and env.end_reason == "never lifted"
    assert env.scorer.lift_step == -1 and math.isnan(env.scorer.grasp_xy)


def test_grasp_far_from_the_target_is_measured_where_the_gripper_closed():
    env = _env(max_steps=4)
    env.reset(2, 5)
    gripper, obj = env.scene.gripper_pos(), env.scene.object_pose(0)[0]
    _hold(env, 1.0)  # closes at the start pose, far from the object
    assert env.scorer.grasp_xy == pytest.approx(np.linalg.norm(gripper[:2] - obj[:2]), abs=2e-3)
    assert env.end_reason == "never lifted"


def test_time_limit_after_lift_when_the_object_is_still_held():
    env = _env(max_steps=45)
    env.reset(0, 11)
    assert _expert_until(env, lambda e: e.scorer.lift_step >= 0) is None
    r = _hold(env, 1.0)
    assert r.truncated and env.end_reason == "time limit after lift" and env.scorer.lift_step > 0


def test_lifted_and_dropped_when_the_gripper_opens_after_the_lift():
    env = _env(max_steps=45)
    env.reset(0, 11)
    assert _expert_until(env, lambda e: e.scorer.lift_step >= 0) is None
    r = _hold(env, 0.0)  # opens over the object's own spot: it falls back to the table
    assert r.truncated and not r.success and env.end_reason == "lifted and dropped"


def test_wrong_object_when_a_distractor_is_picked_up():
    env = _env(max_steps=80)
    for seed in range(40):  # a scene whose first distractor is round: any grasp yaw holds it
        env.reset(0, seed)
        if len(env.layout.objects) > 1 and env.layout.objects[1].shape in ("sphere", "cylinder"):
            break
    else:
        pytest.skip("no scene with a round first distractor")
    o = env.layout.objects[1]
    p, _ = env.scene.object_pose(1)
    rot = gripper_rotation(0.0)
    above = np.array([p[0], p[1], p[2] + 0.08])
    for _ in range(6):
        _to(env, above, 0.0, rot)
    for _ in range(8):
        _to(env, np.array([p[0], p[1], max(p[2], 0.032)]), 0.0, rot)
    for _ in range(4):
        _to(env, env.scene.gripper_pos(), 1.0, rot)
    r = None
    for _ in range(10):
        r = _to(env, np.array([p[0], p[1], 0.16]), 1.0, rot)
        if r.terminated or r.truncated:
            break
    assert r.terminated and env.end_reason == "wrong object", (o, env.scorer.status)
    assert env.scorer.lift_step == -1  # the target never left the table


def test_physics_failure_on_a_non_finite_action():
    env = _env()
    env.reset(0, 2)
    r = env.step(np.full(10, np.nan))
    assert r.terminated and env.end_reason == "physics failure"


def test_time_limit_and_disturbance_for_primitives_without_a_lift():
    env = _env("poke_train", max_steps=5)
    env.reset(0, 1)
    r = _hold(env, 1.0)
    assert r.truncated and env.end_reason == "time limit" and env.scorer.lift_step == -1
    env.reset(0, 1)
    st = env.scorer.status
    st.done, st.reason = True, "disturbed another object"
    assert env.scorer.end_reason(False) == "disturbed"
    assert set(END_REASONS) >= {"success", "never lifted", "lifted and dropped", "wrong object",
                                "time limit after lift", "physics failure"}


def test_privileged_state_follows_the_scene():
    env = _env()
    obs = env.reset(3, 7)
    s = obs["state"]
    assert s.shape == (STATE_DIM,) and s.dtype == np.float32
    o, c = env.layout.objects[0], env.layout.containers[0]
    pos, quat = env.scene.object_pose(0)
    np.testing.assert_allclose(s[0:3], pos, atol=1e-6)
    np.testing.assert_allclose(s[3:6], catalog.shape_half_extents(o.shape, o.size), atol=1e-6)
    yaw = folded_yaw(o.shape, yaw_of_quat(quat))
    np.testing.assert_allclose(s[6:8], [math.sin(yaw), math.cos(yaw)], atol=1e-6)
    np.testing.assert_allclose(s[8:11], env.scene.container_pos(0), atol=1e-6)
    assert tuple(s[11:13]) == pytest.approx((catalog.CONTAINERS[c.kind]["radius"],
                                             catalog.CONTAINERS[c.kind]["height"]))
    # the same positions in the gripper frame: where the delta actions live
    ee = env.scene.gripper_pose10().astype(np.float64)
    for world, local in ((s[0:3], s[13:16]), (s[8:11], s[16:19])):
        target = np.concatenate([world, ee[3:9], [0.0]])
        np.testing.assert_allclose(geometry.delta_action(ee, target)[:3], local, atol=1e-5)
    # symmetry: a cube turned by a quarter turn, a block by a half turn, look the same
    assert folded_yaw("cube", 0.3) == pytest.approx(folded_yaw("cube", 0.3 + math.pi / 2))
    assert folded_yaw("block", 0.3) == pytest.approx(folded_yaw("block", 0.3 + math.pi))
    assert folded_yaw("block", 0.3) != pytest.approx(folded_yaw("block", 0.3 + math.pi / 2))
    assert folded_yaw("sphere", 1.2) == 0.0
    # other primitives: the same width, nothing in it
    poke = _env("poke_train")
    poke.reset(0, 1)
    assert not privileged_state(poke.scene, poke.layout, "poke").any()


def test_torchrl_env_reports_reasons_and_state():
    from otter_exp.envs.torchrl_env import make_env

    env = make_env("pnp_train", image_size=16, max_steps=3)
    td = env.reset()
    assert td["state"].shape == (STATE_DIM,) and int(td["end_reason"]) == -1
    assert int(td["lift_step"]) == -1 and torch.isnan(td["grasp_xy"])
    hold = torch.tensor([0.0] * 3 + [1, 0, 0, 0, 1, 0] + [0.0])
    for _ in range(3):
        td["action"] = hold.clone()
        last = env.step(td)["next"]
        td = last.clone()
    assert bool(last["truncated"]) and END_REASONS[int(last["end_reason"])] == "never lifted"
    env.close()

"""The TorchRL env: specs per primitive, determinism, episode choice, batching and a Collector."""

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from otter_exp.envs import make_batched_env, make_env
from otter_exp.envs.torchrl_env import expert_policy


@pytest.mark.parametrize("suite", ["pnp_train", "poke_unseen", "pour_unseen", "drawer_train"])
def test_check_env_specs_per_primitive(suite):
    env = make_env(suite, image_size=24, max_steps=8, expert=True)
    check_env_specs(env)
    td = env.reset()
    assert td["pixels", "primary"].shape == (24, 24, 3) and td["pixels", "primary"].dtype == torch.uint8
    assert list(td["pixels"].keys()) == ["primary", "wrist"]
    assert td["proprio"].shape == (10,) and td["proprio"].dtype == torch.float32
    assert isinstance(td["instruction"], str) and td["task"] in {t.name for t in env.suite.tasks}
    env.close()


def test_same_seed_same_episodes():
    a, b = (make_env("pnp_unseen", seed=5, image_size=24) for _ in range(2))
    for _ in range(2):
        ta, tb = a.reset(), b.reset()
        assert ta["task"] == tb["task"] and ta["instruction"] == tb["instruction"]
        assert torch.equal(ta["pixels", "primary"], tb["pixels", "primary"])
        act = torch.zeros(10)
        act[3], act[7] = 1.0, 1.0  # identity rotation, no motion
        sa = a.step(ta.set("action", act))
        sb = b.step(tb.set("action", act.clone()))
        assert torch.equal(sa["next", "proprio"], sb["next", "proprio"])


def test_reset_arguments_and_schedule_choose_episodes():
    env = make_env("pnp_train", image_size=16, episodes=[(3, 40), (7, 41)])
    seen = [(int(td["task_index"]), int(td["episode_seed"])) for td in (env.reset() for _ in range(3))]
    assert seen == [(3, 40), (7, 41), (3, 40)]
    td = env.reset(task_index=9, episode_seed=2)
    assert (int(td["task_index"]), int(td["episode_seed"])) == (9, 2)
    assert td["task"] == env.suite.task(9).name
    with pytest.raises(IndexError, match="out of range"):
        make_env("pnp_train", image_size=16, episodes=[(10, 0)])


def test_expert_rollout_and_serial_collector():
    env = make_batched_env(
        "poke_train", 2, image_size=16, max_steps=30, expert=True, episodes=[(0, 1), (1, 2)]
    )
    col = Collector(env, expert_policy, frames_per_batch=40, total_frames=40)
    batch = next(iter(col))
    done = batch["next", "done"].squeeze(-1)
    assert batch.shape == (2, 20) and done.any(dim=1).all()
    assert (batch["next", "score"][done] == 1.0).all()
    # Rewards sum to the episode's score; actions are the expert's deltas, targets absolute.
    first = done[0].nonzero()[0, 0]
    assert batch["next", "reward"][0, : first + 1].sum() == pytest.approx(1.0)
    assert torch.equal(batch["action"], batch["expert_action"])
    col.shutdown()


@pytest.mark.slow
def test_parallel_env_matches_serial():
    kw = dict(image_size=16, max_steps=10, episodes=[(0, 3), (1, 4)])
    ser, par = make_batched_env("pnp_train", 2, **kw), make_batched_env("pnp_train", 2, parallel=True, **kw)
    try:
        a, b = ser.reset(), par.reset()
        assert torch.equal(a["pixels", "primary"], b["pixels", "primary"])
        assert a["task"] == b["task"]
    finally:
        ser.close()
        par.close()


@pytest.mark.parametrize("parallel", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_reset_keys_choose_each_sub_envs_episode(parallel):
    from tensordict import TensorDict

    env = make_batched_env("pnp_unseen", 2, parallel=parallel, image_size=16, max_steps=5)
    try:

        def req():  # reset() writes its outputs into the request: build a fresh one each time
            return TensorDict(
                {"reset_task_index": torch.tensor([6, 2]), "reset_episode_seed": torch.tensor([77, 78])},
                batch_size=[2],
            )

        td = env.reset(req())
        assert td["task_index"].tolist() == [6, 2] and td["episode_seed"].tolist() == [77, 78]
        assert td["reset_task_index"].tolist() == [-1, -1]
        first = td["pixels", "primary"].clone()
        env.reset()
        again = env.reset(req())
        assert torch.equal(again["pixels", "primary"], first)
        free = env.reset()  # no request: drawn, not a replay
        assert free["episode_seed"].tolist() != [77, 78]
    finally:
        env.close()


def test_expert_action_method_drives_a_single_env_to_success():
    env = make_env("drawer_train", image_size=16, max_steps=60)
    td = env.reset(task_index=0, episode_seed=9)
    for _ in range(60):
        action, target = env.expert_action()
        assert action.shape == target.shape == (10,)
        td = env.step(td.set("action", torch.from_numpy(action)))["next"]
        if td["done"]:
            break
    assert bool(td["success"]) and env.last_reason == "drawer opened"
    with pytest.raises(RuntimeError, match="expert=True"):
        make_env("drawer_train", image_size=16, expert=True).expert_action()

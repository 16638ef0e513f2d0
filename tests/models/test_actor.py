"""The TensorDict form of the closed loop drives TorchRL's own rollout and collector."""

import torch
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, TransformedEnv

from otter_exp.envs import make_batched_env
from otter_exp.models.actor import STATE_KEY, ClosedLoopActor
from otter_exp.models.batch import as_strings
from tests.models.test_inference import make


def test_actor_in_env_rollout_equals_select_action_on_the_same_observations():
    env = make_batched_env("pnp_train", 2, image_size=32, max_steps=50, episodes=[(0, 1), (1, 2)])
    policy = make()
    try:
        traj = env.rollout(6, ClosedLoopActor(policy), break_when_any_done=False)  # (2, 6)
    finally:
        env.close()
    assert traj.batch_size == (2, 6)
    assert traj[STATE_KEY, "step"][:, -1].tolist() == [6, 6]  # the state travelled step to step
    assert traj[STATE_KEY, "step"][:, 0].tolist() == [1, 1]  # each step's own state, not the last one
    policy.reset(as_strings(traj[:, 0]["instruction"]))
    for s in range(6):
        obs = {("pixels", c): traj["pixels", c][:, s] for c in policy.cameras}
        obs["proprio"] = traj["proprio"][:, s]
        assert torch.equal(policy.select_action(obs), traj["action"][:, s])


def test_actor_in_a_collector_restarts_the_rows_that_reset():
    base = make_batched_env("pnp_train", 2, image_size=32, max_steps=3, episodes=[(0, 1), (1, 2)])
    env = TransformedEnv(base, InitTracker())
    col = Collector(env, ClosedLoopActor(make()), frames_per_batch=16, total_frames=16)
    try:
        batch = next(iter(col))  # (2, 8): every episode ends after 3 steps and restarts
    finally:
        col.shutdown()
    init = batch["is_init"].squeeze(-1)
    assert init[:, 3].all() and init[:, 6].all()
    assert batch[STATE_KEY, "step"][0].tolist() == [1, 2, 3, 1, 2, 3, 1, 2]


def test_a_trained_runs_closed_loop_forms_agree(tiny_run):
    """A trained run in the world, past several window slides: the TorchRL actor, the explicit
    ``step`` and the LeRobot wrapper give the same bits; the naive public-code loop (a different order
    of float operations: the whole window rerun every step) agrees within float rounding."""
    from benchmarks.naive import NaiveLoop
    from otter_exp.evaluation.load import load_policy

    root, cfg, _ = tiny_run
    policy, _, _ = load_policy(root / "run", device="cpu")
    env = make_batched_env("pnp_train", 2, image_size=int(cfg.encoder.image_size), max_steps=50,
                           cameras=tuple(sorted(cfg.data.cameras)), episodes=[(0, 3), (1, 4)])
    steps = policy.context + 5
    try:
        traj = env.rollout(steps, ClosedLoopActor(policy), break_when_any_done=False)
    finally:
        env.close()
    instructions = as_strings(traj[:, 0]["instruction"])
    obs = []
    for s in range(steps):
        o = {("pixels", c): traj["pixels", c][:, s] for c in policy.cameras}
        obs.append(o | {"proprio": traj["proprio"][:, s]})
    state = policy.init_state(instructions)
    policy.reset(instructions)
    naive = NaiveLoop(policy, "tokens")
    naive.reset(instructions)
    for s, o in enumerate(obs):
        a, state = policy.step(o, state)
        assert torch.equal(a, traj["action"][:, s]) and torch.equal(policy.select_action(o), a)
        torch.testing.assert_close(naive.select_action(o), a, atol=1e-4, rtol=1e-4)

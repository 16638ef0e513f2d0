"""The closed loop's action path, end to end in the world: an expert's absolute targets, cut into H-step
chunks as the policy predicts them, blended by the ensembler and turned into delta actions from the
current pose, still solve the task (also with a per-chunk position error, which ensembling averages)."""

import numpy as np
import pytest
import torch

from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.models.ensemble import TemporalEnsembler


def _expert_targets(env, task_index, seed):
    env.reset(task_index=task_index, episode_seed=seed)
    targets = []
    while True:
        action, target = env.expert_action()
        targets.append(target)
        r = env.step(action)
        if r.terminated or r.truncated:
            assert r.success, r.reason
            return np.stack(targets).astype(np.float32)  # (L, 10)


def _replay(env, task_index, seed, targets, *, horizon, exec_horizon, mode, noise_m, rng):
    obs = env.reset(task_index=task_index, episode_seed=seed)
    ens = TemporalEnsembler(horizon, exec_horizon, mode)
    ens.reset(1, torch.zeros(10))
    for t in range(env.max_steps):
        ee = torch.as_tensor(obs["proprio"], dtype=torch.float32)[None]  # (1, 10)
        if bool(ens.needs_chunk()[0]):
            idx = np.minimum(np.arange(t, t + horizon), len(targets) - 1)
            chunk = torch.as_tensor(targets[idx])[None].clone()  # (1, H, 10) absolute targets
            chunk[..., :3] += torch.as_tensor(rng.normal(0, noise_m, 3), dtype=torch.float32)
            ens.add(chunk, torch.ones(1, dtype=torch.bool))
        r = env.step(ens.act(ee)[0].numpy())
        obs = r.obs
        if r.terminated or r.truncated:
            return r
    return r


@pytest.mark.parametrize("suite,mode,noise_m", [("pnp_train", "exp", 0.01), ("drawer_train", "none", 0.0)])
def test_expert_chunks_through_the_ensembler_solve_the_task(suite, mode, noise_m):
    env = TabletopTaskEnv(suite, max_steps=120, render=False)
    rng = np.random.default_rng(0)
    for i in range(2):
        targets = _expert_targets(env, i, 500 + i)
        r = _replay(env, i, 500 + i, targets, horizon=12, exec_horizon=8, mode=mode, noise_m=noise_m, rng=rng)
        assert r.success, (suite, i, r.reason)

"""The trained-token readout: a ridge head on a policy's own camera tokens reads positions the tokens
carry, not positions they do not, and refuses a camera the policy does not read."""

import numpy as np
import pytest
import torch

from analysis import localise, trained_readout
from tests.analysis.test_localise import DIM, GRID, SyntheticCache, _cell, _dataset


def _policy(cfg):
    torch.manual_seed(0)
    return localise.Probe(cfg, "otter", "primary", DIM, (GRID, GRID)).policy.eval()


def test_reads_positions_the_tokens_carry_and_not_others(tmp_path, compose):
    cfg = compose(["data=tiny", "train=tiny", "eval=tiny", "tasks=tiny", "encoder.pretrained=none"])
    ds = _dataset(tmp_path, episodes=200)
    state = ds.td["state"].numpy()
    policy = _policy(cfg)
    real = SyntheticCache(torch.from_numpy(_cell(state[:, 0:2])), torch.from_numpy(_cell(state[:, 8:10])),
                          torch.Generator().manual_seed(0))
    res = trained_readout.readout(policy, localise.RunData(cfg, ds, real, tmp_path), "primary",
                                  train_episodes=160, lam=1.0)
    for target in localise.TARGETS:
        assert res[f"{target}_mean_guess_cm"] > 10
        assert res[f"{target}_cm"] < 0.5 * res[f"{target}_mean_guess_cm"], res
    # The same tokens when the patches show the things at cells unrelated to where they are: nothing
    # to read on new layouts, whatever the head fitted.
    rng = np.random.default_rng(3)
    shuffled = SyntheticCache(torch.from_numpy(rng.integers(0, GRID * GRID, len(state))),
                              torch.from_numpy(rng.integers(0, GRID * GRID, len(state))),
                              torch.Generator().manual_seed(0))
    res = trained_readout.readout(policy, localise.RunData(cfg, ds, shuffled, tmp_path), "primary",
                                  train_episodes=160, lam=1.0)
    for target in localise.TARGETS:
        assert res[f"{target}_cm"] > 0.8 * res[f"{target}_mean_guess_cm"], res
    with pytest.raises(localise.LocaliseError, match="wrist"):
        trained_readout.readout(policy, localise.RunData(cfg, ds, real, tmp_path), "wrist",
                                train_episodes=160)

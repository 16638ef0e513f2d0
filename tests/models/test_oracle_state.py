"""The oracle-state row: privileged state in place of the camera tokens, the same transformer and head."""

import pytest
import torch

from benchmarks.naive import NaiveLoop
from otter_exp.config import AblationConfig
from otter_exp.models.policy import OtterPolicy
from tests.models.helpers import small_policy_cfg, tiny_encoder

CAMS = ["primary", "wrist"]
B, T, H, D, S = 2, 4, 3, 32, 13
ORACLE = AblationConfig(name="oracle_state", step_input="oracle_state")
INSTR = ["pick up the red cube", "put the blue block in the bowl"]


def oracle_policy(**kw):
    enc = tiny_encoder()
    torch.manual_seed(1)
    return OtterPolicy(small_policy_cfg(**kw), ORACLE, D, CAMS, grid=enc.grid, encoder=enc, state_dim=S)


def vision_policy(grid):
    return OtterPolicy(small_policy_cfg(), AblationConfig(), D, CAMS, grid=grid, encoder=tiny_encoder())


def state_batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "proprio": torch.randn(B, T, 10, generator=g),  # (B, T, 10)
        "state": torch.randn(B, T, S, generator=g),  # (B, T, S)
        "action_chunk": torch.randn(B, T, H, 10, generator=g),  # (B, T, H, 10)
        "step_mask": torch.tensor([[True] * T, [False] + [True] * (T - 1)]),
        "instruction": INSTR,
    }


def test_token_is_as_wide_as_otters_and_only_its_parts_learn():
    policy = oracle_policy()
    otter = vision_policy(policy.grid)
    assert policy.token_width == otter.token_width  # same transformer and head shapes
    assert policy.extract is None and len(policy.vision_pool) == 0
    loss, info = policy(state_batch())
    assert loss.ndim == 0 and torch.isfinite(loss) and "tau/primary" not in info
    loss.backward()
    for name in ("state_embed", "transformer", "head", "text_pool", "proprio_embed"):
        grads = [p.grad for p in getattr(policy, name).parameters()]
        assert grads and all(g is not None for g in grads), name
    assert set(policy.parameter_breakdown()) >= {"state_embedding", "transformer", "text_pooling"}


def test_state_is_normalised_by_its_stats():
    policy = oracle_policy()
    batch = state_batch()
    policy.eval()
    before = policy.predict_action_chunk(batch)
    stats = {k: {"mean": [0.0] * n, "std": [1.0] * n} for k, n in (("action", 10), ("proprio", 10))}
    stats["state"] = {"mean": [0.5] * S, "std": [2.0] * S}
    policy.set_stats(stats)
    shifted = dict(batch, state=batch["state"] * 2.0 + 0.5)
    assert torch.allclose(policy.predict_action_chunk(shifted), before, atol=1e-5)


def test_predict_and_closed_loop_shapes_and_paths_agree():
    policy = oracle_policy().eval()
    chunk = policy.predict_action_chunk(state_batch())
    assert chunk.shape == (B, H, 10)
    one = policy.predict_action_chunk({"proprio": torch.randn(B, 10), "state": torch.randn(B, S),
                                       "instruction": INSTR})
    assert one.shape == (B, H, 10)
    g = torch.Generator().manual_seed(3)
    obs = [{"proprio": torch.randn(B, 10, generator=g) * 0.05, "state": torch.randn(B, S, generator=g),
            ("pixels", "primary"): torch.zeros(B, 32, 32, 3, dtype=torch.uint8)} for _ in range(T + 3)]
    actions = {}
    for naive in (False, "tokens", "features", "frames"):
        loop = NaiveLoop(policy, naive) if naive else policy
        loop.reset(INSTR)
        actions[naive] = torch.stack([loop.select_action(o) for o in obs])  # (steps, B, 10)
    assert actions[False].shape == (T + 3, B, 10) and torch.isfinite(actions[False]).all()
    for naive in ("tokens", "features", "frames"):
        assert torch.allclose(actions[naive], actions[False], atol=1e-4), naive


def test_bad_input_fails_clearly(tmp_path):
    policy = oracle_policy()
    batch = state_batch()
    del batch["state"]
    with pytest.raises(ValueError, match="'state'"):
        policy(batch)
    with pytest.raises(ValueError, match="'state'"):
        policy(dict(state_batch(), state=torch.randn(B, T, S + 1)))
    with pytest.raises(ValueError, match="state_dim"):
        OtterPolicy(small_policy_cfg(), ORACLE, D, CAMS, grid=(4, 4), encoder=None)
    stats = {k: {"mean": [0.0] * 10, "std": [1.0] * 10} for k in ("action", "proprio")}
    with pytest.raises(KeyError, match="state"):
        policy.set_stats(stats)


def test_checkpoint_round_trip_and_refusal_of_a_vision_policy():
    policy = oracle_policy()
    state = policy.checkpoint_state()
    assert any(k.startswith("state_embed.") for k in state["weights"]) and "state_mean" in state["weights"]
    other = oracle_policy()
    other.load_checkpoint_state(state)
    for k, v in other.checkpoint_state()["weights"].items():
        assert torch.equal(v, state["weights"][k]), k
    vision = vision_policy(policy.grid)
    assert "step_input" not in vision.architecture()  # the other rows' checkpoints keep their record
    with pytest.raises(ValueError, match="step_input"):
        vision.load_checkpoint_state(state)

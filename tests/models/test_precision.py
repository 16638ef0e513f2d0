"""bf16 inference (``OtterPolicy.set_inference_dtype``): what is cast, what stays float32, and how far
the actions move."""

import pytest
import torch

from otter_exp.models.transformer import CausalTransformer
from tests.models.test_inference import INSTR, episode_obs, make, rollout


def test_bf16_casts_the_heavy_parts_only_and_actions_stay_close():
    policy = make()
    obs = episode_obs(8)
    ref = rollout(policy, obs, naive=False)  # (S, B, 10) float32
    policy.set_inference_dtype("bf16")
    assert policy.transformer.blocks[0].attn.qkv.weight.dtype == torch.bfloat16
    assert policy.encoder.visual.conv1.weight.dtype == torch.bfloat16
    assert policy.encoder.clip.token_embedding.weight.dtype == torch.bfloat16
    assert policy.encoder.mean.dtype == torch.float32  # pixel normalisation is not rounded
    assert policy.head.weight.dtype == torch.float32
    assert policy.action_mean.dtype == torch.float32
    got = rollout(policy, obs, naive=False)
    assert got.dtype == torch.float32
    diff = (got - ref).abs().max().item()
    assert 0 < diff < 0.05 * ref.abs().max().item()  # rounded, but the same policy


def test_bf16_incremental_path_matches_the_bf16_naive_path():
    policy = make().set_inference_dtype(torch.bfloat16)
    obs = episode_obs(9)
    inc = rollout(policy, obs, naive=False, reset_at=5)
    for naive in ("tokens", "frames"):
        torch.testing.assert_close(rollout(policy, obs, naive=naive, reset_at=5), inc, atol=2e-2, rtol=2e-2)


def test_bf16_transformer_step_equals_its_forward():
    torch.manual_seed(0)
    tf = CausalTransformer(width=32, layers=2, heads=4, mlp_dim=64, context=4).eval().to(torch.bfloat16)
    x = torch.randn(2, 4, 32)  # float32 tokens in, float32 out
    with torch.inference_mode():
        full, _ = tf(x)
        caches = tf.empty_cache(2, x)
        assert caches[0][0].dtype == torch.bfloat16
        steps = [tf.step(x[:, i], torch.full((2,), i), caches) for i in range(4)]
    assert full.dtype == torch.float32 and steps[0].dtype == torch.float32
    torch.testing.assert_close(torch.stack(steps, 1), full, atol=3e-2, rtol=3e-2)


def test_training_refuses_a_bf16_policy_and_fp32_restores_it():
    policy = make()
    batch = {
        "instruction": INSTR[:2],
        "proprio": torch.randn(2, 2, 10),
        "action_chunk": torch.randn(2, 2, policy.horizon, 10),
    } | {("pixels", c): torch.randint(0, 256, (2, 2, 32, 32, 3), dtype=torch.uint8) for c in policy.cameras}
    policy.set_inference_dtype("bf16")
    with pytest.raises(RuntimeError, match="for inference"):
        policy(batch)
    policy.set_inference_dtype("fp32")
    loss, _ = policy(batch)
    assert torch.isfinite(loss)


def test_bad_inference_dtype_is_refused():
    with pytest.raises(ValueError, match="inference dtype"):
        make().set_inference_dtype(torch.float16)


def test_bf16_rope_closed_loop_stays_close_to_float32():
    """With rope the bf16 copy rotates bf16 queries and keys by the float32 table: actions move by
    rounding only, through several slides."""
    policy = make(time_embed="rope")
    obs = episode_obs(9)
    ref = rollout(policy, obs, naive=False)
    got = rollout(policy.set_inference_dtype("bf16"), obs, naive=False)
    assert policy.transformer.rope_table.dtype == torch.float32
    diff = (got - ref).abs().max().item()
    assert 0 < diff < 0.05 * ref.abs().max().item()

"""Closed-loop inference: the incremental path equals the naive one (benchmarks/naive.py); the
explicit state; rotary time; ensembling and receding horizon."""

import pytest
import torch

from benchmarks.naive import NaiveLoop
from otter_exp import geometry
from otter_exp.models.ensemble import TemporalEnsembler
from otter_exp.models.policy import OtterPolicy
from otter_exp.models.transformer import CausalTransformer, rope_table
from tests.models.helpers import ABLATIONS, small_policy_cfg, tiny_encoder

CAMS = ["primary", "wrist"]
INSTR = ["pick up the red cube", "push the blue block", "open the drawer"]


def random_pose(n, g):
    rot = torch.linalg.qr(torch.randn(n, 3, 3, generator=g))[0]
    return torch.cat(
        [torch.randn(n, 3, generator=g) * 0.1, geometry.matrix_to_rot6d(rot), torch.rand(n, 1, generator=g)],
        -1,
    )


def episode_obs(steps, batch=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [
        {
            ("pixels", c): torch.randint(0, 256, (batch, 32, 32, 3), dtype=torch.uint8, generator=g)
            for c in CAMS
        }
        | {"proprio": random_pose(batch, g)}
        for _ in range(steps)
    ]


def make(ablation="otter", **cfg):
    torch.manual_seed(0)
    enc = tiny_encoder()
    policy = OtterPolicy(small_policy_cfg(**cfg), ABLATIONS[ablation], 32, CAMS, enc.grid, encoder=enc)
    policy.set_stats(
        {
            "action": {"mean": torch.randn(10) * 0.1, "std": torch.rand(10) + 0.5},
            "proprio": {"mean": torch.randn(10), "std": torch.rand(10) + 0.5},
        }
    )
    return policy.eval()


def looped(policy, naive):
    """The policy itself (naive False) or a naive loop over it (True: "features", or the mode named)."""
    return NaiveLoop(policy, "features" if naive is True else naive) if naive else policy


def rollout(policy, obs, naive, reset_at=None):
    loop = looped(policy, naive)
    loop.reset(INSTR)
    out = []
    for s, o in enumerate(obs):
        if s == reset_at:
            loop.reset(["close the drawer", INSTR[1], INSTR[2]], done=torch.tensor([True, False, False]))
        out.append(loop.select_action(o))
    return torch.stack(out)


@pytest.mark.parametrize(
    "ablation, ensemble",
    [("otter", "exp"), ("otter", "none"), ("dfp", "uniform"), ("no_fl", "exp"), ("dfp_cls", "exp")],
)
def test_incremental_actions_equal_the_naive_path(ablation, ensemble):
    policy = make(ablation, ensemble=ensemble, exec_horizon=2)
    obs = episode_obs(11)  # context 4: the window slides seven times
    inc = rollout(policy, obs, naive=False, reset_at=6)
    naive = rollout(policy, obs, naive=True, reset_at=6)
    tokens = rollout(policy, obs, naive="tokens", reset_at=6)
    assert inc.shape == (11, 3, 10)
    torch.testing.assert_close(inc, naive, atol=1e-4, rtol=1e-4)  # float32 rounding only
    torch.testing.assert_close(inc, tokens, atol=1e-4, rtol=1e-4)


def test_incremental_chunks_equal_a_stateless_window():
    """exec_horizon 1 without ensembling executes a_0 of a fresh chunk at every step."""
    policy = make(ensemble="none", exec_horizon=1)
    obs = episode_obs(7)
    policy.reset(INSTR)
    for s, o in enumerate(obs):
        action = policy.select_action(o)
        window = obs[max(0, s - 3) : s + 1]
        ctx = {k: torch.stack([w[k] for w in window], 1) for k in window[0]} | {"instruction": INSTR}
        a0 = policy.predict_action_chunk(ctx)[:, 0]
        a0 = geometry.delta_action(
            o["proprio"], geometry.absolute_target(o["proprio"], a0)
        )  # orthonormalised
        torch.testing.assert_close(action, a0, atol=1e-4, rtol=1e-4)


def test_text_once_per_episode_and_each_frame_once():
    policy = make()
    calls = {"text": 0, "image": 0}
    enc = policy.encoder
    text_fn, image_fn = enc.encode_text, enc.encode_image
    enc.encode_text = lambda t: (calls.__setitem__("text", calls["text"] + 1), text_fn(t))[1]
    enc.encode_image = lambda x, **kw: (
        calls.__setitem__("image", calls["image"] + x.shape[0]),
        image_fn(x, **kw),
    )[1]
    obs = episode_obs(6)
    rollout(policy, obs, naive=False)
    assert calls == {"text": 1, "image": 6 * len(CAMS) * 3}  # every frame of every env, once
    calls.update(text=0, image=0)
    rollout(policy, obs, naive=True)
    assert calls == {"text": 6, "image": 6 * len(CAMS) * 3}
    calls.update(text=0, image=0)
    naive_tokens = rollout(policy, obs, naive="tokens")  # the public code: text and the new frame
    assert calls == {"text": 6, "image": 6 * len(CAMS) * 3}
    calls.update(text=0, image=0)
    naive_frames = rollout(policy, obs, naive="frames")  # re-encodes all 4 window slots every step
    assert calls == {"text": 6, "image": 6 * len(CAMS) * 3 * 4}
    ours = rollout(policy, obs, naive=False)
    torch.testing.assert_close(naive_frames, ours, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(naive_tokens, ours, atol=1e-4, rtol=1e-4)


def test_kv_cache_step_equals_full_forward():
    torch.manual_seed(0)
    tf = CausalTransformer(16, layers=2, heads=2, mlp_dim=32, context=5).eval()
    x = torch.randn(3, 5, 16)
    with torch.no_grad():
        full, _ = tf(x)
        caches = tf.empty_cache(3, x)
        steps = [tf.step(x[:, i], torch.full((3,), i), caches) for i in range(5)]
    torch.testing.assert_close(torch.stack(steps, 1), full, atol=1e-5, rtol=1e-4)
    with pytest.raises(ValueError, match="context"):
        tf.step(x[:, 0], torch.full((3,), 5), caches)


def test_window_output_at_one_position_equals_the_full_output():
    torch.manual_seed(0)
    tf = CausalTransformer(16, layers=3, heads=2, mlp_dim=32, context=5).eval()
    x = torch.randn(3, 5, 16)
    valid = torch.arange(5)[None] < torch.tensor([5, 3, 1])[:, None]
    idx = torch.tensor([4, 2, 0])
    with torch.no_grad():
        full, kv_full = tf(x, valid)
        one, kv_one = tf(x, valid, only=idx)
    torch.testing.assert_close(one, full[torch.arange(3), idx], atol=1e-5, rtol=1e-4)
    for (k0, v0), (k1, v1) in zip(kv_full, kv_one):
        torch.testing.assert_close(k1, k0, atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(v1, v0, atol=1e-5, rtol=1e-4)


# ----------------------------------------------------------------------------- ensembling


def pure_translation_chunk(offsets):
    """(B, H, 3) translations with identity rotation and gripper = x offset."""
    b, h, _ = offsets.shape
    eye = geometry.matrix_to_rot6d(torch.eye(3)).expand(b, h, 6)
    return torch.cat([offsets, eye, offsets[..., :1]], -1)


def test_receding_horizon_executes_a_chunk_for_exec_horizon_steps():
    ens = TemporalEnsembler(horizon=4, exec_horizon=3, mode="none")
    ens.reset(1, torch.zeros(1))
    ee = torch.cat([torch.zeros(1, 3), geometry.matrix_to_rot6d(torch.eye(3))[None], torch.zeros(1, 1)], -1)
    requested, executed = [], []
    for s in range(7):
        need = ens.needs_chunk()
        requested.append(bool(need[0]))
        if need.any():
            chunk = pure_translation_chunk(torch.tensor([[[10.0 * s + i, 0, 0] for i in range(4)]]))
            ens.add(geometry.absolute_target(ee[:, None].expand(-1, 4, -1), chunk), need)
        executed.append(ens.act(ee)[0, 0].item())
    assert requested == [True, False, False, True, False, False, True]
    assert executed == [0, 1, 2, 30, 31, 32, 60]


def test_chunks_are_executed_relative_to_the_current_pose():
    g = torch.Generator().manual_seed(3)
    ens = TemporalEnsembler(horizon=3, exec_horizon=3, mode="none")
    ens.reset(2, torch.zeros(1))
    ee0, ee1 = random_pose(2, g), random_pose(2, g)
    chunk = torch.cat([torch.randn(2, 3, 3, generator=g) * 0.05, random_pose(6, g)[:, 3:].view(2, 3, 7)], -1)
    ens.add(geometry.absolute_target(ee0[:, None].expand(-1, 3, -1), chunk), torch.ones(2, dtype=torch.bool))
    ens.act(ee0)
    a1 = ens.act(ee1)  # step 1 from a moved pose
    target = geometry.absolute_target(ee0, chunk[:, 1])
    torch.testing.assert_close(geometry.absolute_target(ee1, a1), target, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("mode", ["exp", "uniform"])
def test_temporal_ensembling_weights(mode):
    k = 0.5
    ens = TemporalEnsembler(horizon=4, exec_horizon=3, mode=mode, k=k)
    ens.reset(1, torch.zeros(1))
    ee = torch.cat([torch.zeros(1, 3), geometry.matrix_to_rot6d(torch.eye(3))[None], torch.zeros(1, 1)], -1)
    outs = []
    for s in range(4):
        assert bool(ens.needs_chunk()[0])  # a new chunk at every step
        chunk = pure_translation_chunk(torch.tensor([[[100.0 * s + i, 0, 0] for i in range(4)]]))
        ens.add(
            geometry.absolute_target(ee[:, None].expand(-1, 4, -1), chunk), torch.ones(1, dtype=torch.bool)
        )
        outs.append(ens.act(ee)[0, 0].item())
    # step 3 blends chunk 1's action 2 (oldest), chunk 2's action 1 and chunk 3's action 0
    vals = torch.tensor([102.0, 201.0, 300.0])
    w = torch.exp(-k * torch.arange(3.0)) if mode == "exp" else torch.ones(3)
    assert outs[0] == pytest.approx(0.0)
    assert outs[3] == pytest.approx(float((vals * w).sum() / w.sum()), rel=1e-5)


def test_blended_rotation_is_orthonormal():
    g = torch.Generator().manual_seed(0)
    ens = TemporalEnsembler(horizon=2, exec_horizon=2, mode="uniform")
    ens.reset(4, torch.zeros(1))
    ee = random_pose(4, g)
    for _ in range(3):
        chunk = torch.cat([torch.zeros(4, 2, 3), random_pose(8, g)[:, 3:].view(4, 2, 7)], -1)
        ens.add(
            geometry.absolute_target(ee[:, None].expand(-1, 2, -1), chunk), torch.ones(4, dtype=torch.bool)
        )
        a = ens.act(ee)
    rows = a[:, 3:9].view(4, 2, 3)
    torch.testing.assert_close(rows @ rows.transpose(1, 2), torch.eye(2).expand(4, 2, 2), atol=1e-5, rtol=0)


def test_cached_features_and_text_features_with_a_partial_reset():
    """No encoder at all: frame features in obs, text features at reset, one env restarted midway."""
    torch.manual_seed(0)
    policy = OtterPolicy(small_policy_cfg(), ABLATIONS["otter"], 32, CAMS, (4, 4)).eval()
    g = torch.Generator().manual_seed(1)
    text, mask = torch.randn(2, 5, 32, generator=g), torch.tensor([[True] * 5, [True] * 3 + [False] * 2])
    new_text = torch.randn(2, 5, 32, generator=g)
    obs = [
        {("patches", c): torch.randn(2, 16, 32, generator=g) for c in CAMS} | {"proprio": random_pose(2, g)}
        for _ in range(9)
    ]
    runs = []
    for naive in (False, True):
        loop = looped(policy, naive)
        loop.reset(text=text, text_mask=mask)
        acts = []
        for s, o in enumerate(obs):
            if s == 5:
                loop.reset(text=new_text, text_mask=mask, done=torch.tensor([False, True]))
            acts.append(loop.select_action(o))
        runs.append(torch.stack(acts))
    torch.testing.assert_close(runs[0], runs[1], atol=1e-4, rtol=1e-4)


def test_actions_are_ordinary_tensors_and_the_episode_survives_grad_mode():
    """select_action runs under inference_mode; what it returns must still be usable anywhere."""
    policy = make()
    obs = episode_obs(3)
    policy.reset(INSTR)
    a = policy.select_action(obs[0])
    assert not a.is_inference() and not a.requires_grad
    a.add_(1.0)  # in-place on the returned action is allowed
    with torch.enable_grad():  # a later step outside any no-grad context still works
        b = policy.select_action(obs[1])
    assert not b.requires_grad
    torch.testing.assert_close(b, rollout(policy, obs[:2], naive=True)[1], atol=1e-4, rtol=1e-4)


def test_packed_linears_follow_the_weights():
    """The oneDNN packs equal F.linear, and a changed weight (optimizer step, load) is repacked."""
    import copy

    import torch.nn.functional as F

    from otter_exp.models.transformer import PackedLinears

    torch.manual_seed(0)
    lin = torch.nn.Linear(24, 36)
    packs = PackedLinears()
    x = torch.randn(2, 5, 24)
    with torch.no_grad():
        torch.testing.assert_close(packs.linear(x, lin.weight, lin.bias), lin(x), atol=1e-5, rtol=1e-5)
        part = packs.linear(x, lin.weight, lin.bias, (12, 36))
        torch.testing.assert_close(part, F.linear(x, lin.weight[12:], lin.bias[12:]), atol=1e-5, rtol=1e-5)
        lin.weight.mul_(-2.0)  # an in-place update, as an optimizer makes
        torch.testing.assert_close(packs.linear(x, lin.weight, lin.bias), lin(x), atol=1e-5, rtol=1e-5)
    y = packs.linear(x, lin.weight, lin.bias)  # autograd on: the plain path, gradients flow
    y.sum().backward()
    assert lin.weight.grad is not None
    assert copy.deepcopy(packs)._packs == {}


@pytest.mark.parametrize("packed", [False, True])
def test_bf16_linears_are_packed_only_where_onednn_can_and_give_the_plain_product(packed, monkeypatch):
    """On an AVX2-only CPU oneDNN's bf16 reorder raises: there the bf16 path must be plain F.linear."""
    import torch.nn.functional as F

    from otter_exp.models.transformer import PackedLinears

    if packed and not PackedLinears.bf16_enabled:
        pytest.skip("this CPU has no oneDNN bf16 linear (AVX512 bw/vl/dq or AVX-NE-CONVERT)")
    monkeypatch.setattr(PackedLinears, "bf16_enabled", packed)
    torch.manual_seed(0)
    lin = torch.nn.Linear(24, 36).to(torch.bfloat16)
    x = torch.randn(2, 5, 24, dtype=torch.bfloat16)
    packs = PackedLinears()
    with torch.no_grad():
        out = packs.linear(x, lin.weight, lin.bias)
    assert out.dtype == torch.bfloat16 and bool(packs._packs) == packed
    torch.testing.assert_close(out.float(), F.linear(x, lin.weight, lin.bias).float(), atol=2e-2, rtol=2e-2)


def test_transformer_in_inference_equals_its_autograd_forward():
    torch.manual_seed(0)
    tr = CausalTransformer(48, 3, 4, 64, 6).eval()
    x, valid = torch.randn(3, 6, 48), torch.rand(3, 6) > 0.3
    ref, _ = tr(x, valid)  # autograd on: F.linear
    with torch.inference_mode():
        out, _ = tr(x, valid)
    torch.testing.assert_close(out, ref.detach(), atol=1e-5, rtol=1e-4)


# ----------------------------------------------------------------------------- speed paths, same values


@pytest.mark.parametrize("readout", ["attn", "value", "out"])
def test_encoder_outputs_asked_for_alone_are_the_full_calls_bits(readout):
    enc = tiny_encoder(readout=readout)
    x = torch.randint(0, 256, (5, 32, 32, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        full = enc.encode_image(x)
        patches = enc.encode_image(x, keys=("patches",))
        cls = enc.encode_image(x, keys=("cls",))
    assert set(patches) == {"patches"} and set(cls) == {"cls"}
    assert torch.equal(patches["patches"], full["patches"])
    assert torch.equal(cls["cls"], full["cls"])
    with pytest.raises(ValueError, match="keys"):
        enc.encode_image(x, keys=("tokens",))


def test_all_valid_window_fast_path_equals_the_masked_one():
    torch.manual_seed(0)
    tf = CausalTransformer(16, layers=3, heads=2, mlp_dim=32, context=5).eval()
    x = torch.randn(3, 5, 16)
    ones = torch.ones(3, 5, dtype=torch.bool)
    idx = torch.tensor([4, 4, 4])
    with torch.no_grad():
        for only in (None, idx):
            fast, kv_fast = tf(x, None, only=only)
            slow, kv_slow = tf(x, ones, only=only)
            torch.testing.assert_close(fast, slow, atol=1e-6, rtol=1e-6)
            for (k0, v0), (k1, v1) in zip(kv_slow, kv_fast):
                torch.testing.assert_close(k1, k0, atol=1e-6, rtol=1e-6)
                torch.testing.assert_close(v1, v0, atol=1e-6, rtol=1e-6)


def test_push_slides_full_rows_and_fills_the_others():
    from otter_exp.models.closed_loop import push

    buf = torch.arange(12.0).view(2, 3, 2)
    val = torch.tensor([[100.0, 101.0], [200.0, 201.0]])
    slid = push(buf, val, torch.tensor([3, 3]))  # steady state: both rows full
    assert torch.equal(slid, torch.cat([buf[:, 1:], val[:, None]], 1))
    mixed = push(buf, val, torch.tensor([3, 1]))  # row 0 slides, row 1 writes slot 1
    assert torch.equal(mixed[0], slid[0])
    assert torch.equal(mixed[1], torch.tensor([[6.0, 7.0], [200.0, 201.0], [10.0, 11.0]]))
    assert torch.equal(buf, torch.arange(12.0).view(2, 3, 2))  # the input is not modified


def test_steady_state_keeps_no_kv_copies_and_matches_after_a_partial_reset():
    """Once every row is full each step recomputes the window, so the episode keeps no KV copies; a
    partial reset then mixes full and filling rows, and actions still equal the naive path's."""
    policy = make(exec_horizon=3)
    obs = episode_obs(9)
    policy.reset(INSTR)
    for o in obs[:6]:
        policy.select_action(o)
    assert bool((policy._state["cache_len"] == -1).all())
    inc = rollout(policy, obs, naive=False, reset_at=5)
    naive = rollout(policy, obs, naive="tokens", reset_at=5)
    torch.testing.assert_close(inc, naive, atol=1e-4, rtol=1e-4)


def test_two_batches_in_turn_through_their_own_states_equal_separate_runs():
    """The model keeps no episode state: two batches of envs stepped in turn through ``step`` with
    their own states act exactly as each does alone through the LeRobot wrapper."""
    policy = make()
    obs_a, obs_b = episode_obs(7, seed=1), episode_obs(7, batch=2, seed=2)
    alone_a = rollout(policy, obs_a, naive=False)
    policy.reset(INSTR[:2])
    alone_b = torch.stack([policy.select_action(o) for o in obs_b])
    state_a, state_b = policy.init_state(INSTR), policy.init_state(INSTR[:2])
    turns_a, turns_b = [], []
    for oa, ob in zip(obs_a, obs_b):
        a, state_a = policy.step(oa, state_a)
        b, state_b = policy.step(ob, state_b)
        turns_a.append(a)
        turns_b.append(b)
    assert torch.equal(torch.stack(turns_a), alone_a)
    assert torch.equal(torch.stack(turns_b), alone_b)
    assert int(state_a["step"][0]) == 7 and state_a.batch_size == (3,)


def test_state_text_from_the_first_observation_and_a_partial_reset_of_stale_rows():
    """No text at init: it comes from the first obs; a done row without new text takes the next obs's."""
    policy = make()
    obs = episode_obs(7)
    ref = rollout(policy, obs, naive=False, reset_at=4)
    state = policy.init_state(batch=3)
    assert "text" not in state.keys()
    got = []
    for s, o in enumerate(obs):
        if s == 4:
            state = policy.reset_state(state, torch.tensor([True, False, False]))
            assert state["text_stale"].tolist() == [True, False, False]
            o = o | {"instruction": ["close the drawer", INSTR[1], INSTR[2]]}
        elif s == 0:
            o = o | {"instruction": INSTR}
        a, state = policy.step(o, state)
        got.append(a)
    # float32 rounding only: only the reset row differs, from its new text on, whose encoding takes
    # another batch shape than in `rollout` (2e-6 apart on an AVX2-only CPU, within 1e-6 on an AVX512 one)
    torch.testing.assert_close(torch.stack(got), ref, atol=1e-5, rtol=1e-4)
    with pytest.raises(ValueError, match="environments"):
        policy.step(episode_obs(1, batch=2)[0], state)


# ----------------------------------------------------------------------------- rotary time


def test_rope_step_equals_the_sliding_forward_over_several_slides():
    """With rope the KV cache survives window slides: stepping 11 tokens through a ring buffer of 4
    slots equals the forward over all 11 with each step attending to the last 4, and a window of at
    most 4 steps is the plain causal forward."""
    torch.manual_seed(0)
    tf = CausalTransformer(16, layers=3, heads=2, mlp_dim=32, context=4, time_embed="rope").eval()
    x = torch.randn(3, 11, 16)
    with torch.no_grad():
        full, _ = tf(x)
        tf.rope_table = rope_table(3, 8)  # a short table: the steps must grow it (positions 3..10)
        caches = tf.empty_cache(3, x)
        steps = [tf.step(x[:, i], torch.full((3,), i), caches) for i in range(11)]
        assert tf.rope_table.shape[0] >= 11
        first, _ = tf(x[:, :4])
        window, _ = tf(x[:, 5:9])
        masked, _ = tf(x, torch.ones(3, 11, dtype=torch.bool))
    torch.testing.assert_close(torch.stack(steps, 1), full, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(masked, full, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(first, full[:, :4], atol=1e-6, rtol=1e-6)  # no slide yet: the window
    assert not torch.allclose(window[:, -1], full[:, 8], atol=1e-3)  # deeper layers saw further back
    absolute = CausalTransformer(16, layers=3, heads=2, mlp_dim=32, context=4).eval()
    with pytest.raises(ValueError, match="context"):
        absolute(x)


def test_rope_closed_loop_equals_the_transformer_over_the_whole_episode():
    """The rope policy's closed loop (one token per step, every step) reproduces the chunks of the
    transformer run over the whole episode's step tokens at once, through several slides; a row
    restarted midway acts as a fresh episode; the architecture record names the time embedding."""
    policy = make(ensemble="none", exec_horizon=1, time_embed="rope")
    assert policy.architecture()["time_embed"] == "rope" and "time_embed" not in make().architecture()
    obs = episode_obs(11)  # context 4: the window slides seven times
    got = rollout(policy, obs, naive=False)
    ctx = {k: torch.stack([o[k] for o in obs], 1) for k in obs[0]} | {"instruction": INSTR}
    with torch.no_grad():
        text = policy.text_features(ctx)
        frames = policy.frame_features(ctx, 2)
        tokens = policy.step_tokens(frames, text, policy.text_token(text), ctx["proprio"])
        h, _ = policy.transformer(tokens)  # (B, 11, W)
    for s, o in enumerate(obs):  # exec_horizon 1, no ensembling: a_0 of the step's own chunk
        target = policy.chunk_targets(h[:, s], o["proprio"])[:, 0]
        torch.testing.assert_close(got[s], geometry.delta_action(o["proprio"], target), atol=1e-4, rtol=1e-4)
    state = policy._state
    assert "tokens" not in state.keys() and int(state["step"][0]) == 11
    restarted = rollout(policy, obs, naive=False, reset_at=6)[6:, 0]  # row 0: "close the drawer" from 6
    fresh = policy.init_state(["close the drawer"])
    for s, o in enumerate(obs[6:]):
        a, fresh = policy.step({k: v[:1] for k, v in o.items()}, fresh)
        torch.testing.assert_close(restarted[s], a[0], atol=1e-5, rtol=1e-4)

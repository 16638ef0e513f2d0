"""The policy: every ablation trains, frozen encoders stay frozen, checkpoints round-trip safely."""

import pytest
import torch

from otter_exp.config import AblationConfig
from otter_exp.models.encoders import Encoder, scratch_vision_tower
from otter_exp.models.policy import OtterPolicy
from tests.models.helpers import ABLATIONS, small_policy_cfg, tiny_clip, tiny_encoder, tokenize

CAMS = ["primary", "wrist"]
B, T, H, D, N = 2, 4, 3, 32, 16


def make_policy(ablation="otter", encoder="frozen", **cfg):
    abl = ABLATIONS[ablation]
    if ablation == "no_clip_vision":
        enc = Encoder(
            tiny_clip(), tokenize, name="tiny", text_tokens=6, scratch_visual=scratch_vision_tower(32, D)
        )
    elif ablation == "finetune_clip":
        enc = tiny_encoder(finetune=True)
    else:
        enc = tiny_encoder() if encoder == "frozen" else None
    torch.manual_seed(1)
    return OtterPolicy(small_policy_cfg(**cfg), abl, D, CAMS, grid=enc.grid if enc else (4, 4), encoder=enc)


def feature_batch(seed=0, pixels=False):
    g = torch.Generator().manual_seed(seed)
    batch = {
        "proprio": torch.randn(B, T, 10, generator=g),
        "action_chunk": torch.randn(B, T, H, 10, generator=g),
        "chunk_mask": torch.rand(B, T, H, generator=g) > 0.2,
        "step_mask": torch.tensor([[True] * T, [False] + [True] * (T - 1)]),
    }
    for cam in CAMS:
        if pixels:
            batch[("pixels", cam)] = torch.randint(0, 256, (B, T, 32, 32, 3), dtype=torch.uint8, generator=g)
        else:
            batch[("patches", cam)] = torch.nn.functional.normalize(
                torch.randn(B, T, N, D, generator=g), dim=-1
            )
            batch[("cls", cam)] = torch.randn(B, T, D, generator=g).half()
    return batch


@pytest.mark.parametrize("ablation", list(ABLATIONS))
def test_forward_backward_each_ablation(ablation):
    policy = make_policy(ablation)
    trainable = policy.encoder.trainable
    batch = feature_batch(pixels=trainable)
    batch["instruction"] = ["pick up the red cube", "push the blue block"]
    loss, info = policy(batch)
    assert loss.ndim == 0 and torch.isfinite(loss) and set(info) >= {"loss", "l1_pos", "l1_rot", "l1_grip"}
    loss.backward()
    # every part of the policy present in this ablation learns
    for name, part in policy.named_children():
        if name == "encoder":
            continue
        grads = [p.grad for p in part.parameters()]
        assert grads and all(g is not None for g in grads), name
    enc_grads = [p.grad is not None for p in policy.encoder.parameters() if p.requires_grad]
    assert any(enc_grads) == trainable
    if ablation == "finetune_clip":
        assert policy.encoder.clip.visual.conv1.weight.grad is not None
    if ablation == "no_clip_vision":
        assert policy.encoder.scratch_visual.conv1.weight.grad is not None
        assert all(p.grad is None for p in policy.encoder.clip.parameters())


def test_no_gradient_reaches_a_frozen_encoder():
    policy = make_policy("otter")
    batch = feature_batch(pixels=True)
    batch["instruction"] = ["pick up the red cube", "push the blue block"]
    loss, _ = policy(batch)
    loss.backward()
    assert all(p.grad is None and not p.requires_grad for p in policy.encoder.parameters())
    assert policy.extract["primary"].logit_scale.grad is not None


def test_trainable_encoder_refuses_cached_features():
    policy = make_policy("finetune_clip")
    batch = feature_batch()
    batch["instruction"] = ["a", "b"]
    with pytest.raises(KeyError, match="pixels"):
        policy(batch)
    with pytest.raises(ValueError, match="trainable encoder"):
        OtterPolicy(small_policy_cfg(), AblationConfig(name="ft", finetune_encoder=True), D, CAMS, (4, 4))


def test_loss_is_l1_in_normalised_space_over_valid_entries():
    policy = make_policy("otter", encoder=None)
    mean, std = torch.randn(10), torch.rand(10) + 0.5
    policy.set_stats(
        {"action": {"mean": mean, "std": std}, "proprio": {"mean": torch.zeros(10), "std": torch.ones(10)}}
    )
    batch = feature_batch()
    batch["text"] = torch.randn(B, 5, D)
    batch["text_mask"] = torch.tensor([[True] * 5, [True, True, False, False, False]])
    with torch.no_grad():
        pred, step_mask = policy._window(batch)
        loss, _ = policy(batch)
    target = (batch["action_chunk"] - mean) / std
    mask = step_mask[..., None] & batch["chunk_mask"]
    ref = (pred - target).abs()[mask].mean()
    torch.testing.assert_close(loss, ref)
    # targets of padded steps or past the episode's end do not matter
    batch["action_chunk"][~mask] = 1e6
    with torch.no_grad():
        torch.testing.assert_close(policy(batch)[0], ref)


def test_padding_either_side_gives_the_same_predictions():
    policy = make_policy("otter", encoder=None).eval()
    batch = feature_batch()
    batch["text"] = torch.randn(B, 5, D)
    batch["step_mask"] = torch.ones(B, T, dtype=torch.bool)
    short = {k: (v[:, : T - 1] if k != "text" else v) for k, v in batch.items() if k not in ("step_mask",)}
    with torch.no_grad():
        ref = policy._window(short)[0]  # (B, T-1, H, A)
        left = {
            k: (torch.cat([torch.zeros_like(v[:, :1]), v], 1) if k != "text" else v) for k, v in short.items()
        }
        left["step_mask"] = torch.tensor([[False] + [True] * (T - 1)] * B)
        right = {
            k: (torch.cat([v, torch.zeros_like(v[:, :1])], 1) if k != "text" else v) for k, v in short.items()
        }
        right["step_mask"] = torch.tensor([[True] * (T - 1) + [False]] * B)
        torch.testing.assert_close(policy._window(left)[0][:, 1:], ref, atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(policy._window(right)[0][:, :-1], ref, atol=1e-5, rtol=1e-4)
        # predict_action_chunk picks the latest valid step
        chunk = policy.predict_action_chunk(left)
        torch.testing.assert_close(chunk, policy.unnormalize_action(ref[:, -1]), atol=1e-5, rtol=1e-4)


def test_checkpoint_round_trip_excludes_frozen_encoder(tmp_path):
    """checkpoint_state() through the run's checkpoint IO (safetensors + JSON) and through torch's
    default-safe loader gives the same policy back."""
    import json

    from otter_exp.runtime.checkpoint import STATE, load_policy_state, policy_state_to_files

    policy = make_policy("otter")
    policy.set_stats(
        {
            "action": {"mean": torch.arange(10.0), "std": torch.ones(10) * 2},
            "proprio": {"mean": torch.ones(10), "std": torch.ones(10)},
        }
    )
    state = policy.checkpoint_state()
    assert not any(k.startswith("encoder.") for k in state["weights"])
    assert "action_mean" in state["weights"]
    (tmp_path / STATE).write_text(json.dumps({"policy_meta": policy_state_to_files(state, tmp_path)}))
    torch.save(state, tmp_path / "policy.pt")
    for loaded in (load_policy_state(tmp_path), torch.load(tmp_path / "policy.pt", weights_only=True)):
        other = make_policy("otter")
        with torch.no_grad():
            other.head.weight.zero_()
        other.load_checkpoint_state(loaded)
        for k, v in policy.state_dict().items():
            torch.testing.assert_close(other.state_dict()[k], v)


def test_checkpoint_of_a_trainable_encoder_holds_its_trainable_weights():
    state = make_policy("no_clip_vision").checkpoint_state()
    enc_keys = [k for k in state["weights"] if k.startswith("encoder.")]
    assert enc_keys and all(k.startswith("encoder.scratch_visual.") for k in enc_keys)
    make_policy("no_clip_vision").load_checkpoint_state(state)


def test_loading_another_architecture_or_encoder_fails_clearly():
    state = make_policy("otter").checkpoint_state()
    with pytest.raises(ValueError, match="n_layers: checkpoint=2 policy=3"):
        make_policy("otter", n_layers=3).load_checkpoint_state(state)
    with pytest.raises(ValueError, match="fusion"):
        make_policy("dfp").load_checkpoint_state(state)
    other = make_policy("otter")
    with torch.no_grad():
        other.encoder.clip.visual.proj.add_(1.0)
    other.encoder._weights_id = None
    with pytest.raises(ValueError, match="trained on encoder"):
        other.load_checkpoint_state(state)


def test_tensordict_batches_with_string_instructions():
    from tensordict import NonTensorData, NonTensorStack, TensorDict

    policy = make_policy("otter")
    plain = feature_batch()
    plain["instruction"] = ["pick up the red cube", "push it"]
    td = TensorDict({k: v for k, v in plain.items() if k != "instruction"}, batch_size=[B])
    td["instruction"] = NonTensorStack(*(NonTensorData(s) for s in plain["instruction"]))
    with torch.no_grad():
        torch.testing.assert_close(policy(td)[0], policy(plain)[0])


def test_closed_loop_refuses_a_batch_that_does_not_match_reset():
    policy = make_policy("otter").eval()
    policy.reset(["a", "b", "c"])
    obs = {"proprio": torch.zeros(2, 10)} | {("patches", c): torch.randn(2, N, D) for c in CAMS}
    with pytest.raises(ValueError, match="3 environments"):
        policy.select_action(obs)


def test_rope_policy_trains_pads_like_absolute_and_its_checkpoint_names_it():
    """time_embed=rope: the loss trains every transformer weight, left padding computes what the
    unpadded steps compute, and a rope checkpoint refuses an absolute-time policy (and back)."""
    policy = make_policy("otter", time_embed="rope")
    batch = feature_batch() | {"instruction": ["pick up the red cube", "push the blue block"]}
    loss, _ = policy(batch)
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.transformer.parameters())
    with torch.no_grad():
        pred, _ = policy._window(batch)  # row 1 is left-padded by one step
        short = {k: v[1:] if k == "instruction" else v[1:, 1:] for k, v in batch.items() if k != "step_mask"}
        torch.testing.assert_close(policy._window(short)[0][0], pred[1, 1:], atol=1e-5, rtol=1e-4)
    state = policy.checkpoint_state()
    with pytest.raises(ValueError, match="time_embed"):
        make_policy("otter").load_checkpoint_state(state)
    with pytest.raises(ValueError, match="time_embed"):
        policy.load_checkpoint_state(make_policy("otter").checkpoint_state())
    make_policy("otter", time_embed="rope").load_checkpoint_state(state)

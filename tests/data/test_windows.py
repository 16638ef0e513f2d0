import torch

from otter_exp.data.windows import WindowSampler, action_chunks
from otter_exp.geometry import absolute_target


def test_windows_pad_and_mask_at_both_episode_ends():
    s = WindowSampler(starts=[0, 5], lengths=[5, 3], context=3, horizon=4)
    w = s.windows_at(torch.tensor([0, 6, 4]))  # ep0 step0, ep1 step1, ep0 step4
    assert w.frames.tolist() == [[0, 0, 0], [5, 5, 6], [2, 3, 4]]
    assert w.step_mask.tolist() == [[False, False, True], [False, True, True], [True, True, True]]
    assert w.episode.tolist() == [0, 1, 0]
    # ep1 has rows 5..7: targets past row 7 repeat it and are masked.
    assert w.chunk_frames[1, 2].tolist() == [6, 7, 7, 7]
    assert w.chunk_mask[1, 2].tolist() == [True, True, False, False]
    # ep0's last context step (row 4) sees only itself.
    assert w.chunk_mask[2, 2].tolist() == [True, False, False, False]


def test_sampling_is_uniform_over_frames_and_reproducible():
    s = WindowSampler(starts=[0, 10], lengths=[10, 30], context=2, horizon=1)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    a, b = s.sample(4000, g1), s.sample(4000, g2)
    assert torch.equal(a.frames, b.frames)
    share = (a.episode == 1).float().mean().item()
    assert abs(share - 0.75) < 0.04
    assert (a.frames >= 0).all() and (a.frames < 40).all()


def test_action_chunks_recover_the_targets():
    g = torch.Generator().manual_seed(0)
    n = 6
    pos = torch.randn(n, 3, generator=g)
    rot = torch.linalg.qr(torch.randn(n, 3, 3, generator=g))[0]
    rot = rot * torch.det(rot)[:, None, None]  # proper rotations
    proprio = torch.cat([pos, rot[:, :2].reshape(n, 6), torch.rand(n, 1, generator=g)], -1)
    target = proprio.roll(-1, 0)
    s = WindowSampler([0], [n], context=2, horizon=3)
    w = s.windows_at(torch.tensor([3]))
    ch = action_chunks(proprio, target, w)
    assert ch.shape == (1, 2, 3, 10)
    back = absolute_target(proprio[w.frames][:, :, None].expand_as(ch), ch)
    assert torch.allclose(back, target[w.chunk_frames], atol=1e-5)


def test_bad_episode_table_fails_clearly():
    import pytest

    with pytest.raises(ValueError, match="at least one step"):
        WindowSampler([0], [0], 2, 2)


def test_pad_mode_supervises_targets_past_the_end_with_the_last_one():
    import pytest

    mask = WindowSampler(starts=[0, 5], lengths=[5, 3], context=3, horizon=4)
    pad = WindowSampler(starts=[0, 5], lengths=[5, 3], context=3, horizon=4, past_end="pad")
    at = torch.tensor([0, 6, 4])
    wm, wp = mask.windows_at(at), pad.windows_at(at)
    assert torch.equal(wm.chunk_frames, wp.chunk_frames)  # the same (clamped) targets ...
    assert wp.chunk_mask.all() and not wm.chunk_mask.all()  # ... all of them in the loss
    assert wp.chunk_frames[1, 2].tolist() == [6, 7, 7, 7]  # past row 7: "stay at the last target"
    with pytest.raises(ValueError, match="train.chunk_pad"):
        WindowSampler([0], [3], 2, 2, past_end="repeat")

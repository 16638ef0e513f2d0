"""analysis.robot_pointing: pointing and the shape probe on the robot's own first frames."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from analysis import robot_pointing as rp
from otter_exp.pretrain.dense_targets import coverage, on_patches


@pytest.fixture(scope="module")
def frames():
    return rp.first_frames("pnp_train", 3, 96) + rp.first_frames("pnp_unseen", 2, 96)


@pytest.fixture(scope="module")
def tiny():
    clip, tok, readout, size = rp.load_encoder("emb_tiny", "none")
    return clip, tok


def test_first_frames_name_their_target_and_segment_it(frames):
    for f in frames:
        color, shape = f["objects"][0]
        assert f"{color} {shape}" in f["instruction"]
        for cam in rp.CAMERAS:
            assert f["rgb"][cam].shape == (96, 96, 3) and f["seg"][cam].shape == (96, 96)
        assert (f["seg"]["primary"] == 0).sum() > 0  # the target is in view of the primary camera


def test_pointing_hits_exactly_where_the_features_point(frames, tiny, monkeypatch):
    clip, tok = tiny
    grid = clip.visual.grid_size[0]
    target = {}

    def fake_patches(clip_, frame, cam, readout):  # the target's patches along e0, every other along e1
        seg = target["seg"]
        on = torch.from_numpy(on_patches(coverage(seg, [0], grid)[:, 0])).float()  # (N,)
        return torch.stack([on, 1 - on], 1)  # (N, 2)

    def fake_text(clip_, tokens, k):
        return torch.tensor([[[1.0, 0.0]] * tokens.shape[1]]), None  # every token along e0

    monkeypatch.setattr(rp, "text_features", fake_text)
    monkeypatch.setattr(rp, "_patches", fake_patches)
    for f in frames:
        for cam in rp.CAMERAS:  # one camera at a time, so the fake knows which seg it reads
            one = {**f, "seg": {c: f["seg"][cam] for c in rp.CAMERAS},
                   "rgb": {c: f["rgb"][cam] for c in rp.CAMERAS}}
            target["seg"] = f["seg"][cam]
            df = rp.pointing(clip, tok, [one], "attn")
            assert len(df) == len(rp.CAMERAS) * len(rp.ROLES)
            assert df.hit.all() and not df.on_same_color.any()
    # Pointed the other way, nothing hits.
    away = torch.tensor([0.0, 1.0])
    monkeypatch.setattr(rp, "text_features", lambda c, t, k: (away.expand(1, t.shape[1], 2), None))
    target["seg"] = frames[0]["seg"]["primary"]
    one = {**frames[0], "seg": {c: frames[0]["seg"]["primary"] for c in rp.CAMERAS}}
    assert not rp.pointing(clip, tok, [one], "attn").hit.any()


def test_a_container_of_the_targets_colour_is_its_own_condition(frames, tiny, monkeypatch):
    """A bowl or plate of the object's colour (the world has them) is where an encoder that never saw
    one points for the object's words: the row says so."""
    from otter_exp.pretrain.corpus import CONTAINER_SEG

    clip, tok = tiny
    grid = clip.visual.grid_size[0]
    f = next(f for f in frames if f["containers"] and not any(o[0] == f["objects"][0][0]
                                                             for o in f["objects"][1:]))
    color = f["objects"][0][0]
    one = {**f, "seg": {c: f["seg"]["primary"] for c in rp.CAMERAS},
           "containers": [f["containers"][0], (color, "plate")] + f["containers"][2:]}
    assert (one["seg"]["primary"] == CONTAINER_SEG + 1).any(), "the test needs the second container in view"

    def fake_patches(clip_, frame, cam, readout):  # the coloured container's patches along e0
        on = torch.from_numpy(on_patches(coverage(one["seg"]["primary"], [CONTAINER_SEG + 1], grid)[:, 0]))
        return torch.stack([on.float(), 1 - on.float()], 1)  # (N, 2)

    along_e0 = torch.tensor([1.0, 0.0])
    monkeypatch.setattr(rp, "text_features", lambda c, t, k: (along_e0.expand(1, t.shape[1], 2), None))
    monkeypatch.setattr(rp, "_patches", fake_patches)
    df = rp.pointing(clip, tok, [one], "attn")
    assert set(df.condition) == {"same_color_container"}
    assert df.on_container.all() and not df.hit.any() and not df.on_same_color.any()
    assert "on_container" in rp.summarise(df).columns


def test_real_pointing_table_covers_every_condition_it_sees(frames, tiny):
    clip, tok = tiny
    df = rp.pointing(clip, tok, frames, "attn")
    assert len(df) == len(frames) * len(rp.CAMERAS) * len(rp.ROLES)
    table = rp.summarise(df)
    assert set(table.camera) == set(rp.CAMERAS) and set(table.role) == set(rp.ROLES)
    assert ((table.hit >= 0) & (table.hit <= 1)).all() and table.n.sum() == len(df)


def test_shape_probe_reads_separable_features_and_not_noise(frames, tiny, monkeypatch):
    clip, tok = tiny
    rng = np.random.default_rng(0)
    y = torch.tensor(rng.integers(len(rp.SHAPES), size=240))
    colors = ["red"] * len(y)
    d = clip.visual.output_dim
    sep = torch.nn.functional.normalize(torch.nn.functional.one_hot(y, d).float()
                                        + 0.05 * torch.randn(len(y), d), dim=-1)
    monkeypatch.setattr(rp, "_object_features", lambda *a, **k: (sep, y, colors))
    assert rp.shape_probe(clip, tok, frames, "attn", steps=300)["linear_probe"] >= 0.95
    noise = torch.nn.functional.normalize(torch.randn(len(y), d), dim=-1)
    monkeypatch.setattr(rp, "_object_features", lambda *a, **k: (noise, y, colors))
    assert rp.shape_probe(clip, tok, frames, "attn", steps=300)["linear_probe"] <= 0.4


def test_bad_input_fails_clearly():
    with pytest.raises(ValueError, match="unknown embedded encoder"):
        rp.load_encoder("emb_huge")
    with pytest.raises(ValueError, match="not an embedded encoder"):
        rp.load_encoder("vitb32")
    with pytest.raises(ValueError, match="does not name"):
        rp._role_positions(["move", "the", "red", "cube"], "blue", "cube")


def test_each_frame_is_encoded_once_per_camera(frames, tiny, monkeypatch):
    """Pointing and the shape probe read the same frames: the encoder runs once per frame and camera."""
    clip, tok = tiny
    calls = []
    real = rp.patch_features

    def counting(clip_, x, readout):
        calls.append(readout)
        return real(clip_, x, readout)

    monkeypatch.setattr(rp, "patch_features", counting)
    few = [{k: v for k, v in f.items() if k != "_patches"} for f in frames[:2]]
    rp.pointing(clip, tok, few, "attn")
    rp._object_features(clip, few, "attn")
    assert len(calls) == len(few) * len(rp.CAMERAS)


def test_container_words_hit_where_the_features_point(frames, tiny, monkeypatch):
    """Features that put the target container along e0 and everything else along e1: every container
    word whose token reads e0 hits it; read along e1, none does."""
    clip, tok = tiny
    grid = clip.visual.grid_size[0]
    assert all(f["containers"] for f in frames)  # pick-and-place scenes hold their containers
    assert any((f["seg"]["primary"] == rp.CONTAINER_SEG).any() for f in frames)  # and segment them

    def fake_patches(clip_, frame, cam, readout):
        on = torch.from_numpy(on_patches(coverage(frame["seg"][cam], [rp.CONTAINER_SEG], grid)[:, 0])).float()
        return torch.stack([on, 1 - on], 1)  # (N, 2)

    monkeypatch.setattr(rp, "_patches", fake_patches)
    def along(v):
        return lambda c, t, k: (torch.tensor([[v] * t.shape[1]]), None)  # every token along v

    monkeypatch.setattr(rp, "text_features", along([1.0, 0.0]))
    df = rp.container_pointing(clip, tok, frames, "attn")
    assert len(df) > 0 and set(df.role) == {"cont_color", "cont_kind"}
    assert df.hit.all() and not df.on_other.any()
    assert set(df.condition) <= {"same_color_container", "same_kind_container", "other"}
    table = rp.summarise(df, wrong="on_other")
    assert "on_other" in table.columns and table.n.sum() == len(df)
    monkeypatch.setattr(rp, "text_features", along([0.0, 1.0]))
    assert not rp.container_pointing(clip, tok, frames, "attn").hit.any()
    with pytest.raises(ValueError, match="does not name"):
        rp._container_positions(["move", "the", "red", "cube", "to", "the", "gray", "bowl"], "tan", "bowl")


def test_word_similarity_reads_the_shape_and_colour_words(tiny, monkeypatch):
    clip, tok = tiny
    got = rp.word_similarity(clip, tok)
    assert set(got) == {"shape_word", "colour_word"} and all(-1 <= v <= 1 for v in got.values())
    # Features that are one-hot in the row (every sentence its own direction at every position): 0;
    # features equal across rows: 1.
    monkeypatch.setattr(rp, "text_features", lambda c, t, k: (torch.eye(t.shape[0])[:, None].expand(
        t.shape[0], t.shape[1], t.shape[0]), None))
    assert rp.word_similarity(clip, tok) == {"shape_word": 0.0, "colour_word": 0.0}
    same = lambda c, t, k: (torch.ones(t.shape[0], t.shape[1], 2) / 2**0.5, None)  # noqa: E731
    monkeypatch.setattr(rp, "text_features", same)
    assert rp.word_similarity(clip, tok) == {"shape_word": 1.0, "colour_word": 1.0}

"""The dense objective: targets from the segmentation, the two losses, bad input."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from otter_exp.models.embedded import WordTokenizer
from otter_exp.pretrain.corpus import CONTAINER_SEG, GRIPPER_SEG
from otter_exp.pretrain.data import Corpus
from otter_exp.pretrain.dense_targets import SHAPE_TEXTS, TABLE, build_targets, coverage, token_roles
from otter_exp.pretrain.loss import patch_entity_loss, patch_mass_loss


def _rec():
    return {
        "objects": [
            {"color": "red", "shape": "cube", "px": 64, "cx": 4.0, "cy": 4.0},
            {"color": "red", "shape": "sphere", "px": 64, "cx": 20.0, "cy": 4.0},
        ],
        "containers": [{"kind": "bowl", "color": "black", "visible": True, "px": 128, "cx": 8.0, "cy": 28.0}],
        "drawer": None,
        "gripper": {"px": 0, "cx": -1.0, "cy": -1.0},
    }


def _seg():
    seg = np.full((32, 32), -1, dtype=np.int8)  # a 4 x 4 grid of 8-px patches
    seg[0:8, 0:8] = 0  # red cube: patch 0
    seg[0:8, 16:24] = 1  # red sphere: patch 2
    seg[24:32, 0:16] = CONTAINER_SEG  # black bowl: patches 12, 13
    return seg


def test_coverage_counts_each_code_per_patch():
    cov = coverage(_seg(), [0, CONTAINER_SEG, GRIPPER_SEG], 4)  # (16, 3)
    assert cov.shape == (16, 3)
    assert cov[0, 0] == 1 and cov[12, 1] == 1 and cov[13, 1] == 1 and cov[:, 2].sum() == 0


def test_targets_name_every_entity_and_the_tokens_of_the_instruction():
    rng = np.random.default_rng(0)
    d = build_targets(_seg()[None], [_rec()], 4, rng, focus=[0])
    assert d.texts[0] == TABLE and set(d.texts[1:]) == {"the red cube", "the red sphere", "the black bowl"}
    assert d.cover.shape == (1, 16, 4) and torch.allclose(d.cover.sum(-1), torch.ones(1, 16))
    assert d.ent_on.shape == (3, 16)  # three entities, the table is not queried
    assert d.shape_cover.shape == (1, 16, len(SHAPE_TEXTS))
    assert d.shape_cover[0, 0, SHAPE_TEXTS.index("the cube")] == 1  # objects only: the bowl has no shape
    assert d.shape_cover[0, 2, SHAPE_TEXTS.index("the sphere")] == 1 and d.shape_cover[0, 12].sum() == 0
    words = d.instructions[0].split()
    assert "cube" in words and "bowl" in words  # a pick-and-place phrasing: a container is in view
    by_pos = {int(p): on for p, on in zip(d.tok_pos, d.tok_on)}
    roles = token_roles(words, _rec(), {"object": 0, "container": 0})
    assert by_pos[roles["obj_color"]].nonzero().flatten().tolist() == [0, 2]  # "red": both red objects
    assert by_pos[roles["obj_shape"]].nonzero().flatten().tolist() == [0]  # "cube": the cube only
    assert by_pos[roles["eot"]].nonzero().flatten().tolist() == [0]
    assert by_pos[roles["cont_kind"]].nonzero().flatten().tolist() == [12, 13]


def test_token_roles_follow_the_tokenizer_positions():
    tok = WordTokenizer.load()
    text = "move the red cube to the black bowl"
    roles = token_roles(tok.words(text), _rec(), {"object": 0, "container": 0})
    ids = tok(text)[0]
    assert tok.vocab[ids[roles["obj_shape"]]] == "cube" and tok.vocab[ids[roles["cont_kind"]]] == "bowl"
    assert ids[roles["eot"]] == tok.eot_id


def test_targets_on_a_rendered_corpus(train_corpus):
    c = Corpus(train_corpus)
    segs = np.asarray(c.seg[:8])
    d = build_targets(segs, c.records[:8], 12, np.random.default_rng(1))
    assert (
        d.cover.shape == (8, 144, len(d.texts))
        and (d.cover >= 0).all()
        and (d.cover.sum(-1) <= 1 + 1e-5).all()
    )
    with pytest.raises(ValueError, match="one record per image"):
        build_targets(segs, c.records[:7], 12, np.random.default_rng(1))
    with pytest.raises(ValueError, match="grid"):
        build_targets(segs, c.records[:8], 7, np.random.default_rng(1))


def _toy(seed=0, b=3, n=16, c=4, dim=8):
    g = torch.Generator().manual_seed(seed)
    patches = torch.randn(b, n, dim, generator=g)
    ent = F.normalize(torch.randn(c, dim, generator=g), dim=-1)
    labels = torch.randint(0, c, (b, n), generator=g)
    cover = F.one_hot(labels, c).float()  # (B, N, C)
    return patches, ent, cover


def test_patch_entity_loss_falls_when_patches_learn_their_entity():
    patches, ent, cover = _toy()
    patches.requires_grad_(True)
    scale = torch.tensor(np.log(10.0))
    opt = torch.optim.SGD([patches], lr=1.0)
    first = None
    for _ in range(30):
        loss = patch_entity_loss(F.normalize(patches, dim=-1), ent, cover, scale)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.dim() == 0 and loss.item() < 0.5 * first


def test_patch_mass_loss_is_minus_log_softmax_mass_and_falls():
    patches, ent, _ = _toy()
    on = torch.zeros(3, 16, dtype=torch.bool)
    on[:, 5] = True
    q = ent[:3]
    scale = torch.tensor(0.0)
    p = F.normalize(patches, dim=-1)
    ref = -torch.log_softmax(torch.einsum("md,mnd->mn", q, p), -1)[:, 5].mean()
    assert torch.allclose(patch_mass_loss(q, p, on, scale), ref, atol=1e-6)
    patches.requires_grad_(True)
    opt = torch.optim.SGD([patches], lr=1.0)
    losses = []
    for _ in range(30):
        loss = patch_mass_loss(q, F.normalize(patches, dim=-1), on, torch.tensor(np.log(10.0)))
        losses.append(loss.item())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert losses[-1] < 0.5 * losses[0]


def test_dense_losses_refuse_bad_input():
    patches, ent, cover = _toy()
    s = torch.tensor(1.0)
    with pytest.raises(ValueError, match="does not match"):
        patch_entity_loss(patches, ent[:3], cover, s)
    with pytest.raises(ValueError, match="no patch is covered"):
        patch_entity_loss(patches, ent, torch.zeros_like(cover), s)
    with pytest.raises(ValueError, match="zero weight"):
        patch_entity_loss(patches, ent, cover, s, weight=torch.zeros(3, 16))
    with pytest.raises(ValueError, match="at least one target patch"):
        patch_mass_loss(ent[:3], patches, torch.zeros(3, 16, dtype=torch.bool), s)
    with pytest.raises(ValueError, match="queries"):
        patch_mass_loss(ent[:2], patches, torch.ones(3, 16, dtype=torch.bool), s)

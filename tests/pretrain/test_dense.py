"""The dense objective: targets from the segmentation, the two losses, bad input."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from otter_exp.models.embedded import WordTokenizer
from otter_exp.pretrain.corpus import CONTAINER_SEG, GRIPPER_SEG
from otter_exp.pretrain.data import Corpus
from otter_exp.pretrain.dense_targets import COMBOS, SHAPE_TEXTS, TABLE, build_targets, coverage, token_roles
from otter_exp.pretrain.loss import (
    attention_centre_loss,
    patch_entity_loss,
    patch_mass_loss,
    patch_offset_loss,
)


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
    # the red sphere is a same-colour twin of the cube: the shape word and EOT queries are marked
    # (only shape tells the two apart), the colour and container words are not
    twin = {int(p): bool(t) for p, t in zip(d.tok_pos, d.tok_twin)}
    assert twin[roles["obj_shape"]] and twin[roles["eot"]]
    assert not twin[roles["obj_color"]] and not twin[roles["cont_kind"]]
    # the shape word and EOT carry the red cube's (colour, shape) class for the word shape term; others -1
    combo = {int(p): int(k) for p, k in zip(d.tok_pos, d.tok_combo)}
    assert combo[roles["obj_shape"]] == combo[roles["eot"]] == COMBOS.index(("red", "cube"))
    assert combo[roles["obj_color"]] == combo[roles["cont_kind"]] == -1
    assert d.combo_cover[0, 0, COMBOS.index(("red", "cube"))] == 1
    assert d.combo_cover[0, 2, COMBOS.index(("red", "sphere"))] == 1 and d.combo_cover[0, 12].sum() == 0
    alone = _rec()
    alone["objects"][1]["color"] = "blue"
    d = build_targets(_seg()[None], [alone], 4, np.random.default_rng(0), focus=[0])
    assert len(d.tok_twin) == len(d.tok_pos) and not d.tok_twin.any()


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
    # per-query weights: a weighted mean of the per-query terms (weight 1 everywhere = unweighted)
    per = -torch.log_softmax(torch.einsum("md,mnd->mn", q, p), -1)[:, 5]  # (3,)
    w = torch.tensor([4.0, 1.0, 1.0])
    assert torch.allclose(patch_mass_loss(q, p, on, scale, w), (per * w).sum() / 6, atol=1e-6)
    assert torch.allclose(patch_mass_loss(q, p, on, scale, torch.ones(3)), ref, atol=1e-6)
    for bad in (torch.ones(2), torch.tensor([1.0, -1.0, 1.0]), torch.zeros(3)):
        with pytest.raises(ValueError, match="weight"):
            patch_mass_loss(q, p, on, scale, bad)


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


def test_position_targets_give_offsets_and_token_centres_in_patch_units():
    seg = _seg()
    seg[8:12, 0:8] = 0  # the cube now also covers the top half of patch 4: centroid y = 6 px
    d = build_targets(seg[None], [_rec()], 4, np.random.default_rng(0), focus=[0])
    assert d.offset.shape == (1, 16, 2) and d.offset_w.shape == (1, 16)
    # cube pixels: x 0-7, y 0-11 -> centroid (4, 6) px = (0.5, 0.75) patches; patch 0's centre (0.5, 0.5)
    assert torch.allclose(d.offset[0, 0], torch.tensor([0.0, 0.25])) and d.offset_w[0, 0] == 1
    assert torch.allclose(d.offset[0, 4], torch.tensor([0.0, -0.75]))  # patch 4's centre (0.5, 1.5)
    assert torch.allclose(d.offset[0, 12], torch.tensor([0.5, 0.0]))  # the bowl: centroid (1, 3.5)
    assert d.offset_w[0, 1] == 0 and d.offset_w[0, 15] == 0  # table-only patches carry no offset
    words = d.instructions[0].split()
    roles = token_roles(words, _rec(), {"object": 0, "container": 0})
    by_pos = {int(p): c for p, c in zip(d.tok_pos, d.tok_centre)}
    assert torch.allclose(by_pos[roles["obj_shape"]], torch.tensor([0.5, 0.75]))
    assert torch.allclose(by_pos[roles["cont_kind"]], torch.tensor([1.0, 3.5]))
    assert torch.isnan(by_pos[roles["obj_color"]]).all()  # the colour word names both red objects


def test_offset_and_centre_losses_are_exact_at_their_optimum_and_fall():
    patches, ent, _ = _toy(b=2, n=16)
    offset = torch.zeros(2, 16, 2)
    offset[:, 3] = torch.tensor([0.25, -0.5])
    w = torch.zeros(2, 16)
    w[:, 3] = 1
    head = torch.nn.Linear(8, 2)
    p = F.normalize(patches, dim=-1).requires_grad_(True)
    opt = torch.optim.Adam([p, *head.parameters()], lr=0.05)
    losses = []
    for _ in range(60):
        loss = patch_offset_loss(p, head, offset, w)
        losses.append(loss.item())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert losses[-1] < 0.1 * losses[0]
    assert patch_offset_loss(p, head, offset, torch.zeros(2, 16)).item() == 0  # nothing to read
    # Eq. 4's centre: a query matching patch 5 (x 1.5, y 1.5 on a 4 x 4 grid) alone, at a high scale
    q = F.normalize(torch.randn(1, 8), dim=-1)
    one = torch.full((1, 16, 8), 0.0)
    one[0, 5] = q[0]
    centre = torch.tensor([[1.5, 1.5]])
    assert attention_centre_loss(q, one, centre, torch.tensor(np.log(100.0)), 4).item() < 1e-3
    assert attention_centre_loss(q, one, torch.tensor([[np.nan, np.nan]]), torch.tensor(0.0), 4).item() == 0
    uniform = attention_centre_loss(q, one, centre + 1, torch.tensor(0.0), 4)  # spread: centre (2, 2)
    assert uniform.item() > 0
    with pytest.raises(ValueError, match="grid"):
        attention_centre_loss(q, one, centre, torch.tensor(0.0), 3)
    with pytest.raises(ValueError, match="do not match"):
        patch_offset_loss(p, head, offset[:, :3], w)

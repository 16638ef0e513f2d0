"""Eq. 4 against a direct recomputation, the temperature's parametrisation and clamp, the PE."""

import math

import pytest
import torch
import torch.nn.functional as F

from otter_exp.models.extraction import CrossAttentionFusion, TextAwareExtraction, sincos_pos_embed
from tests.models.helpers import tiny_encoder


def test_eq4_on_open_clip_features_matches_a_direct_recomputation():
    enc = tiny_encoder()
    with torch.no_grad():
        f_v = enc.encode_image(torch.randn(2, 3, 32, 32))["patches"]  # (2, 16, 32)
        f_l, _ = enc.encode_text(["pick the red cube", "open the drawer"])  # (2, 6, 32)
        ext = TextAwareExtraction(32, enc.grid, tau_init=0.05)
        f_vl = ext(f_l, f_v)
    pe = sincos_pos_embed(32, (4, 4))
    for b in range(2):
        for k in range(6):
            sims = torch.stack([torch.dot(f_l[b, k], f_v[b, n]) for n in range(16)]) / 0.05
            w = torch.exp(sims - sims.max())
            w = w / w.sum()
            ref = sum(w[n] * (f_v[b, n] + pe[n]) for n in range(16))
            torch.testing.assert_close(f_vl[b, k], ref, atol=1e-5, rtol=1e-4)


def test_tau_is_a_log_scale_clamped_at_100():
    ext = TextAwareExtraction(8, (2, 2), tau_init=0.07)
    assert [n for n, _ in ext.named_parameters()] == ["logit_scale"]
    assert math.isclose(ext.logit_scale.item(), math.log(1 / 0.07), rel_tol=1e-6)
    with torch.no_grad():
        ext.logit_scale.fill_(10.0)  # exp(10) >> 100
    assert math.isclose(ext.scale().item(), 100.0, rel_tol=1e-5)
    assert math.isclose(ext.tau.item(), 0.01, rel_tol=1e-5)
    with torch.no_grad():
        ext.logit_scale.fill_(-5.0)
    assert math.isclose(ext.scale().item(), 1.0)  # tau never grows past 1 nor reaches 0
    with pytest.raises(ValueError):
        TextAwareExtraction(8, (2, 2), tau_init=0.001)


def test_tau_receives_gradient_and_sharpens_selection():
    f_v = F.normalize(torch.randn(1, 4, 8), dim=-1)
    f_l = f_v[:, :1].clone()  # the text token equals patch 0
    ext = TextAwareExtraction(8, (2, 2), tau_init=0.5)
    ext(f_l, f_v).sum().backward()
    assert ext.logit_scale.grad is not None and ext.logit_scale.grad.abs() > 0
    soft = ext.attention(f_l, f_v)[0, 0, 0]
    with torch.no_grad():
        ext.logit_scale.fill_(math.log(100))
    assert ext.attention(f_l, f_v)[0, 0, 0] > soft > 0.25


def test_position_embeddings():
    pe = sincos_pos_embed(16, (3, 4))
    assert pe.shape == (12, 16)
    # 2-D: patches in one row share the row half, patches in one column share the column half
    assert torch.equal(pe[0, :8], pe[3, :8]) and torch.equal(pe[0, 8:], pe[4, 8:])
    assert not torch.equal(pe[0], pe[1])
    one = sincos_pos_embed(16, (3, 4), "1d")
    assert one.shape == (12, 16) and torch.unique(one, dim=0).shape[0] == 12
    with pytest.raises(ValueError):
        sincos_pos_embed(6, (2, 2))
    with pytest.raises(ValueError, match="grid"):
        TextAwareExtraction(16, (3, 4))(torch.randn(1, 2, 16), torch.randn(1, 9, 16))


def test_position_embedding_base_and_scale():
    """pos_scale multiplies the table; a smaller pos_base spreads its frequencies over the grid."""
    pe = sincos_pos_embed(32, (4, 4))
    assert torch.allclose(pe.norm(dim=1), torch.full((16,), 4.0))  # rows have norm sqrt(dim / 2)
    assert torch.allclose(sincos_pos_embed(32, (4, 4), scale=0.25), 0.25 * pe)
    # The slowest row frequency is 1/base rad per patch: with base 10 the last column pair still
    # turns by 0.3 rad across a 4-patch row, with MAE's 10000 by only 3e-4 (and a bit).
    slow = sincos_pos_embed(32, (4, 4), base=10.0)
    assert not torch.allclose(slow, pe)
    assert (slow[12, 7] - slow[0, 7]).abs() > 100 * (pe[12, 7] - pe[0, 7]).abs()
    ext = TextAwareExtraction(32, (4, 4), pos_base=10.0, pos_scale=0.5)
    assert torch.allclose(ext.pos_embed, 0.5 * slow)
    with pytest.raises(ValueError, match="pos_base"):
        sincos_pos_embed(32, (4, 4), base=1.0)
    with pytest.raises(ValueError, match="pos_scale"):
        TextAwareExtraction(32, (4, 4), pos_scale=0.0)


def test_saved_configs_get_new_keys_defaults():
    from omegaconf import OmegaConf

    from otter_exp.config import fill_defaults

    old = OmegaConf.create({"policy": {"name": "old", "pos_embed": "2d"}, "seed": 3})
    cfg = fill_defaults(old)
    assert cfg.policy.pos_scale == 1.0 and cfg.policy.pos_base == 10000.0
    assert cfg.policy.name == "old" and cfg.seed == 3  # what the run saved is kept


def test_xattn_fusion_is_learned_and_shaped_like_eq4():
    fusion = CrossAttentionFusion(16, (2, 2), heads=2)
    out = fusion(torch.randn(3, 5, 16), torch.randn(3, 4, 16))
    assert out.shape == (3, 5, 16)
    assert sum(p.numel() for p in fusion.parameters()) == 4 * (16 * 16 + 16)

import pytest
import torch

from otter_exp.models.embedded import create_embedded
from otter_exp.pretrain.readout import patch_features


@pytest.fixture(scope="module")
def clip():
    torch.manual_seed(0)
    return create_embedded("otter-emb-tiny", "none")


def test_out_readout_is_open_clips_token_output(clip):
    x = torch.randn(2, 3, 96, 96)
    clip.visual.output_tokens = True
    try:
        _, tokens = clip.visual(x)  # (B, N, W) after ln_post
    finally:
        clip.visual.output_tokens = False
    ref = torch.nn.functional.normalize(tokens @ clip.visual.proj, dim=-1)
    got = patch_features(clip, x, "out")
    assert got.shape == (2, 144, 64)  # 12 x 12 patches of 8 px, embed dim 64
    assert torch.allclose(got, ref, atol=1e-5)


def test_value_and_attn_readouts(clip):
    x = torch.randn(2, 3, 96, 96)
    v = clip.visual
    h = v._embeds(x)
    for blk in v.transformer.resblocks[:-1]:
        h = blk(h)
    last = v.transformer.resblocks[-1]
    y = last.ln_1(h)
    attn = last.attn(y, y, y, need_weights=False)[0]
    # The block's first residual branch is exactly the attention readout.
    assert torch.allclose(h + attn, h + last.ls_1(last.attention(y)), atol=1e-6)
    ref_attn = torch.nn.functional.normalize(v.ln_post(attn[:, 1:]) @ v.proj, dim=-1)
    assert torch.allclose(patch_features(clip, x, "attn"), ref_attn, atol=1e-5)
    # The value path: out_proj(W_v y + b_v) per token, no mixing across tokens.
    e = 2 * last.attn.embed_dim
    w, b = last.attn.in_proj_weight[e:], last.attn.in_proj_bias[e:]
    ref_value = v.ln_post(last.attn.out_proj(y @ w.T + b)[:, 1:]) @ v.proj
    assert torch.allclose(patch_features(clip, x, "value", normalize=False), ref_value, atol=1e-5)
    with pytest.raises(ValueError, match="readout"):
        patch_features(clip, x, "cls")


@pytest.mark.parametrize("readout", ["attn", "value", "out"])
def test_one_pass_gives_open_clips_embedding_and_the_readout(clip, readout):
    from otter_exp.pretrain.readout import image_and_patches

    x = torch.randn(2, 3, 96, 96)
    img, patches = image_and_patches(clip, x, readout)
    assert torch.allclose(img, clip.encode_image(x, normalize=True), atol=1e-5)
    assert torch.allclose(patches, patch_features(clip, x, readout), atol=1e-5)

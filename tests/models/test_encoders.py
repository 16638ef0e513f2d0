"""Encoders: shapes, features recomputed by hand from open_clip's own modules, weights handling."""

import time

import open_clip
import pytest
import torch
import torch.nn.functional as F
from open_clip.model import convert_weights_to_lp
from open_clip.transformer import QuickGELU

from otter_exp.config import AblationConfig, EncoderConfig
from otter_exp.models.clip_weights import checkpoint_format, load_open_clip, read_state_dict
from otter_exp.models.encoders import Encoder, build_encoder
from tests.models.helpers import tiny_encoder, tokenize


def _hand_attention(blk, x):
    """X_attn of a ResidualAttentionBlock recomputed from its nn.MultiheadAttention weights."""
    attn = blk.attn
    h = blk.ln_1(x)  # (B, L, C)
    c, heads = attn.embed_dim, attn.num_heads
    q, k, v = F.linear(h, attn.in_proj_weight, attn.in_proj_bias).split(c, dim=-1)
    b, n, _ = q.shape
    split = lambda t: t.view(b, n, heads, c // heads).transpose(1, 2)  # (B, h, L, hd)
    w = (split(q) @ split(k).transpose(-1, -2) / (c // heads) ** 0.5).softmax(-1)
    y = (w @ split(v)).transpose(1, 2).reshape(b, n, c)
    return attn.out_proj(y), attn.out_proj(
        F.linear(h, attn.in_proj_weight[2 * c :], attn.in_proj_bias[2 * c :])
    )


def _hand_tokens(visual, images):
    x = visual.conv1(images).flatten(2).transpose(1, 2)
    x = torch.cat([visual.class_embedding.expand(x.shape[0], 1, -1), x], 1) + visual.positional_embedding
    x = visual.ln_pre(x)
    for blk in visual.transformer.resblocks[:-1]:
        x = blk(x)
    return x


def test_readouts_match_a_recomputation_from_open_clip_modules():
    enc = tiny_encoder()
    images = torch.randn(3, 3, 32, 32)
    with torch.no_grad():
        x = _hand_tokens(enc.clip.visual, images)
        last = enc.clip.visual.transformer.resblocks[-1]
        x_attn, x_value = _hand_attention(last, x)
        x_out = last(x)
        project = lambda t: F.normalize(enc.clip.visual.ln_post(t[:, 1:]) @ enc.clip.visual.proj, dim=-1)
        for readout, ref in (("attn", x_attn), ("value", x_value), ("out", x_out)):
            enc.readout = readout
            out = enc.encode_image(images)
            assert out["patches"].shape == (3, 16, 32)
            torch.testing.assert_close(out["patches"], project(ref), atol=1e-5, rtol=1e-4)
        # CLS: exactly CLIP's own normalised image embedding
        torch.testing.assert_close(
            out["cls"], enc.clip.encode_image(images, normalize=True), atol=1e-5, rtol=1e-4
        )
    assert torch.allclose(out["patches"].norm(dim=-1), torch.ones(3, 16), atol=1e-5)


def test_text_features_are_per_token_projections_of_the_full_context():
    enc = tiny_encoder()
    texts = ["pick up the red cube", "open drawer"]
    tokens = tokenize(texts)
    clip = enc.clip
    with torch.no_grad():
        f_l, mask = enc.encode_text(texts)
        x = clip.token_embedding(tokens) + clip.positional_embedding
        x = clip.ln_final(clip.transformer(x, attn_mask=clip.attn_mask))  # all 16 tokens
        ref = F.normalize(x @ clip.text_projection, dim=-1)[:, :6]
    assert f_l.shape == (2, 6, 32) and mask.dtype == torch.bool
    torch.testing.assert_close(f_l, ref, atol=1e-5, rtol=1e-4)
    # SOT + 5 words + EOT overflows K=6: all real; SOT + 2 words + EOT: 4 real tokens
    assert mask.tolist() == [[True] * 6, [True] * 4 + [False] * 2]


def test_preprocess_accepts_uint8_and_float_layouts():
    enc = tiny_encoder()
    frames = torch.randint(0, 256, (2, 48, 64, 3), dtype=torch.uint8)
    a = enc.preprocess(frames)
    b = enc.preprocess(frames.float() / 255)
    c = enc.preprocess(frames.permute(0, 3, 1, 2).float() / 255)
    assert a.shape == (2, 3, 32, 32)
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(a, c)
    with pytest.raises(ValueError, match="channels-last"):
        enc.preprocess(frames.permute(0, 3, 1, 2).contiguous())
    with torch.no_grad():
        assert enc.encode_image(frames)["patches"].shape == (2, 16, 32)


def test_vitb32_random_init_shapes_and_interface():
    enc = build_encoder(EncoderConfig(name="vitb32", model="ViT-B-32", pretrained="none", feature_dim=512))
    assert enc.grid == (7, 7) and enc.feature_dim == 512 and not enc.trainable
    assert all(not p.requires_grad for p in enc.parameters())
    with torch.no_grad():
        out = enc.encode_image(torch.randint(0, 256, (1, 224, 224, 3), dtype=torch.uint8))
        f_l, mask = enc.encode_text(["put the apple in the bowl"])
    assert out["patches"].shape == (1, 49, 512) and out["cls"].shape == (1, 512)
    assert f_l.shape == (1, 15, 512) and mask.sum() == 8  # SOT, 6 words, EOT
    assert abs(enc.flops_per_image() / 1e9 - 8.82) < 0.01
    assert enc.weights_id == enc.weights_id and len(enc.weights_id) == 16


def test_embedded_encoder_plugs_in():
    cfg = {
        "name": "emb_tiny",
        "kind": "embedded",
        "model": "otter-emb-tiny",
        "pretrained": "none",
        "readout": "value",
        "image_size": 96,
    }
    enc = build_encoder(cfg)
    d = enc.feature_dim
    with torch.no_grad():
        out = enc.encode_image(torch.randint(0, 256, (2, 96, 96, 3), dtype=torch.uint8))
        f_l, mask = enc.encode_text(["pick up the red block", "push the cube"])
    n = enc.grid[0] * enc.grid[1]
    assert out["patches"].shape == (2, n, d) and f_l.shape == (2, 15, d)
    assert mask[:, 0].all() and not mask.all()


def test_scratch_vit_is_trainable_and_text_stays_frozen():
    cfg = EncoderConfig(name="vitb32", model="ViT-B-32", pretrained="none", image_size=224, feature_dim=512)
    # build on the tiny CLIP to stay fast: same code path as build_encoder's scratch branch
    from otter_exp.models.encoders import Encoder, scratch_vision_tower
    from tests.models.helpers import tiny_clip

    tower = scratch_vision_tower(96, 32)
    assert tower.transformer.width == 192 and len(tower.transformer.resblocks) == 6
    assert tower.conv1.kernel_size == (6, 6)  # 16 * 96 / 224 = 6.9 -> nearest divisor of 96 is 6
    assert scratch_vision_tower(224, 32).conv1.kernel_size == (16, 16)
    enc = Encoder(tiny_clip(), tokenize, name="tiny", scratch_visual=scratch_vision_tower(32, 32))
    assert enc.vision_trainable and not enc.text_trainable and enc.readout == "out"
    assert all(p.requires_grad for p in enc.scratch_visual.parameters())
    assert not any(p.requires_grad for p in enc.clip.parameters())
    assert cfg.kind == "open_clip"


def test_scratch_vit_beside_an_embedded_stand_in_is_smaller_on_the_same_grid():
    """Beside the embedded CLIP stand-in the no_clip_vision tower keeps the paper's relation (a smaller
    ViT than the CLIP it replaces): the stand-in's patch and width, half its layers, the same grid."""
    from otter_exp.models.encoders import embedded_vision_cfg, encoder_geometry, scratch_vision_tower
    from otter_exp.models.flops import image_gflops

    enc_cfg = {"kind": "embedded", "model": "otter-emb-small", "image_size": 96, "feature_dim": 96}
    stand_in = embedded_vision_cfg(enc_cfg)
    tower = scratch_vision_tower(96, 96, stand_in)
    assert tower.conv1.kernel_size == (stand_in["patch_size"],) * 2
    assert tower.transformer.width == stand_in["width"]
    assert len(tower.transformer.resblocks) == stand_in["layers"] // 2
    ablation = AblationConfig(name="no_clip_vision", vision="scratch_vit")
    assert encoder_geometry(enc_cfg, ablation) == encoder_geometry(enc_cfg) == (96, (12, 12))
    assert image_gflops(enc_cfg, ablation) < 0.6 * image_gflops(enc_cfg)
    assert embedded_vision_cfg({"kind": "open_clip", "model": "ViT-B-32"}) is None
    with pytest.raises(ValueError, match="not a multiple"):
        scratch_vision_tower(100, 96, stand_in)


def test_missing_weights_fail_at_once_with_the_ways_to_provide_them(tmp_path):
    start = time.monotonic()
    with pytest.raises(RuntimeError, match="encoder.pretrained=/path") as err:
        load_open_clip("ViT-B-32", "openai", cache_dir=str(tmp_path))
    assert time.monotonic() - start < 20
    assert "encoder.cache_dir" in str(err.value) and "pretrained=none" in str(err.value)
    with pytest.raises(ValueError, match="neither a file nor a tag"):
        load_open_clip("ViT-B-32", "no-such-tag")


def test_local_checkpoint_file_loads(tmp_path):
    from otter_exp.models.embedded import register_model_configs

    register_model_configs()  # a small architecture known to open_clip by name
    clip = load_open_clip("otter-emb-tiny", "none")
    path = tmp_path / "tiny.pt"
    torch.save(clip.state_dict(), path)
    again = load_open_clip("otter-emb-tiny", str(path))
    torch.testing.assert_close(again.visual.proj, clip.visual.proj)


def _random_tiny(quick_gelu: bool):
    """otter-emb-tiny (a small architecture open_clip knows by name), random weights, fixed seed."""
    from otter_exp.models.embedded import register_model_configs

    register_model_configs()
    torch.manual_seed(0)
    return open_clip.create_model("otter-emb-tiny", pretrained=None, force_quick_gelu=quick_gelu)


def _uses_quick_gelu(clip) -> bool:
    return any(isinstance(m, QuickGELU) for m in clip.modules())


@pytest.mark.parametrize("style", ["torchscript_state_dict", "fp16_conversion"])
def test_openai_state_dict_gets_quick_gelu(tmp_path, style):
    """A plain state dict as OpenAI's weights come (its TorchScript model's ``state_dict()``, or
    ``clip.load`` on a GPU: fp16 projections, fp32 norms) builds QuickGELU under a GELU model name."""
    ref = _random_tiny(quick_gelu=True)
    if style == "fp16_conversion":
        convert_weights_to_lp(ref, torch.float16)
        state = ref.state_dict()
        ref.float()
    else:
        state = {**ref.state_dict(), "input_resolution": torch.tensor(96), "context_length": torch.tensor(16),
                 "vocab_size": torch.tensor(134)}
    path = tmp_path / "openai_style.pt"
    torch.save(state, path)
    clip = load_open_clip("otter-emb-tiny", str(path))
    assert _uses_quick_gelu(clip) and not _uses_quick_gelu(_random_tiny(quick_gelu=False))
    images = torch.randn(2, 3, 96, 96)
    gelu = _random_tiny(quick_gelu=False)
    gelu.load_state_dict(ref.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(clip.encode_image(images), ref.encode_image(images))
        # the silent GELU build this replaces: same weights, other features
        assert (gelu.encode_image(images) - ref.encode_image(images)).abs().max() > 1e-4


def test_ambiguous_plain_state_dict_is_refused_with_the_model_to_use(tmp_path):
    """A plain fp32 state dict under ViT-B-32 (which OpenAI's QuickGELU weights exist for) could be either
    activation: refused before anything is built, naming the -quickgelu model."""
    path = tmp_path / "plain.pt"
    torch.save(_random_tiny(quick_gelu=False).state_dict(), path)  # its keys are ViT-B-32's key names
    with pytest.raises(ValueError, match="encoder.model=ViT-B-32-quickgelu"):
        load_open_clip("ViT-B-32", str(path))


def test_checkpoint_formats(tmp_path):
    state = _random_tiny(quick_gelu=False).state_dict()
    assert checkpoint_format("x.pt", state, wrapped=False) == "plain"
    assert checkpoint_format("x.pt", state, wrapped=True) == "open_clip"
    assert checkpoint_format("/hub/open_clip_model.safetensors", state, wrapped=False) == "open_clip"
    assert checkpoint_format("x.pt", {**state, "vocab_size": torch.tensor(134)}, wrapped=False) == "openai"
    torch.save({"epoch": 3, "state_dict": {f"module.{k}": v for k, v in state.items()}}, tmp_path / "c.pt")
    assert read_state_dict(str(tmp_path / "c.pt"))[1] is True


def test_weights_id_tells_the_activation():
    ref = _random_tiny(quick_gelu=True)
    gelu = _random_tiny(quick_gelu=False)
    gelu.load_state_dict(ref.state_dict())
    ids = {Encoder(c, tokenize, name="t").weights_id for c in (ref, gelu)}
    assert len(ids) == 2


def test_finetune_encoder_is_trainable():
    enc = build_encoder(
        EncoderConfig(name="vitb32", model="ViT-B-32", pretrained="none", feature_dim=512),
        AblationConfig(name="finetune_clip", finetune_encoder=True),
    )
    assert enc.trainable and enc.clip.visual.conv1.weight.requires_grad
    assert not enc.clip.logit_scale.requires_grad


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, model, dim, grid", [("vitb16", "ViT-B-16", 512, 14), ("vitl14", "ViT-L-14", 768, 16)]
)
def test_large_towers_random_init_shapes(name, model, dim, grid):
    enc = build_encoder(EncoderConfig(name=name, model=model, pretrained="none", feature_dim=dim))
    with torch.no_grad():
        out = enc.encode_image(torch.randint(0, 256, (1, 224, 224, 3), dtype=torch.uint8))
        f_l, _ = enc.encode_text(["stack the cups"])
    assert (
        enc.grid == (grid, grid)
        and out["patches"].shape == (1, grid * grid, dim)
        and f_l.shape == (1, 15, dim)
    )


def test_a_conv_stem_encoder_encodes_frames_for_the_policy():
    """encoder=emb_small_conv through build_encoder and the policy's encode path (the ConvStem has no
    single ``weight`` to read the dtype from, as the linear patch embedding has)."""
    from otter_exp.config import compose

    cfg = compose(["encoder=emb_small_conv", "encoder.pretrained=none"], check=True)
    enc = build_encoder(cfg.encoder, cfg.ablation).eval()
    frames = torch.randint(0, 256, (2, 96, 96, 3), dtype=torch.uint8)
    with torch.no_grad():
        out = enc.encode_image(enc.preprocess(frames))
    assert out["patches"].shape == (2, 144, enc.feature_dim) and out["cls"].shape == (2, enc.feature_dim)
    assert torch.allclose(out["patches"].norm(dim=-1), torch.ones(2, 144), atol=1e-5)

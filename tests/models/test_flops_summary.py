"""FLOPs per image against open_clip's published profile and FlopCounterMode; the summary stage."""

import pytest
import torch
from open_clip.transformer import VisionTransformer
from torch.utils.flop_counter import FlopCounterMode

from otter_exp.config import EncoderConfig
from otter_exp.models.flops import image_gflops, measured_flops, vision_tower_flops
from otter_exp.summary import format_summary


@pytest.mark.parametrize("model, published", [("ViT-B-32", 8.82), ("ViT-B-16", 35.1), ("ViT-L-14", 162.0)])
def test_matches_open_clip_published_profile(model, published):
    assert image_gflops(EncoderConfig(name=model, model=model)) == pytest.approx(published, abs=0.05)


def test_analytic_count_equals_flop_counter_with_attention():
    torch.manual_seed(0)
    tower = VisionTransformer(
        image_size=32, patch_size=8, width=64, layers=2, heads=2, mlp_ratio=4.0, output_dim=32
    )
    assert measured_flops(tower) == vision_tower_flops(tower)
    # the trap the counter falls into under no_grad: the fused attention path goes uncounted
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        tower(torch.randn(1, 3, 32, 32))
    assert counter.get_total_flops() < vision_tower_flops(tower)


def test_embedded_and_scratch_counts_need_no_weights():
    emb = image_gflops({"kind": "embedded", "model": "otter-emb-tiny", "image_size": 96})
    scratch = image_gflops(
        {"kind": "scratch_vit", "model": "ViT-B-32", "image_size": 224, "feature_dim": 512}
    )
    assert 0 < emb < 1 and 0 < scratch < 2



def test_a_conv_stem_is_counted_from_its_convolutions():
    from otter_exp.models.embedded import create_embedded

    conv = create_embedded("otter-emb-small-conv", "none").visual
    linear = create_embedded("otter-emb-small", "none").visual
    assert measured_flops(conv) == vision_tower_flops(conv)
    cfg = {"kind": "embedded", "image_size": 96}
    assert image_gflops({**cfg, "model": "otter-emb-small-conv"}) == vision_tower_flops(conv) / 1e9
    # the same transformer: only the patch embedding's count differs
    stem = conv.conv1.macs(96) * 2
    embed = 2 * 144 * 96 * 3 * 8 * 8
    assert vision_tower_flops(conv) - stem == vision_tower_flops(linear) - embed

@pytest.mark.parametrize("scale", [[], ["scale=paper"]], ids=["default_scale", "paper"])
def test_summary_prints_the_paper_count(compose, scale):
    """Table 4's counts with ViT-L/14 whatever the scale: scale changes budgets and context only."""
    vitl = [*scale, "encoder=vitl14", "encoder.pretrained=none"]
    text = format_summary(compose([*vitl, "policy=base"]))
    assert text.splitlines()[-1] == "trainable_params=11790522"
    assert "10,842,240" in text and "693,248" in text and "169,728" in text
    large = format_summary(compose([*vitl, "policy=large"]))
    assert large.splitlines()[-1] == "trainable_params=25516986"

"""The paper's parameter counts (Table 4), reached exactly, and how ablations change the token."""

import pytest

from otter_exp.config import AblationConfig, PolicyConfig
from otter_exp.models.policy import OtterPolicy

PAPER = {
    "base": (dict(n_layers=4, mlp_dim=512), 10_842_240, 11_790_522),
    "large": (dict(n_layers=8, mlp_dim=768), 24_568_704, 25_516_986),
}


@pytest.mark.parametrize("size", ["base", "large"])
def test_paper_parameter_counts(size):
    kw, transformer, total = PAPER[size]
    policy = OtterPolicy(
        PolicyConfig(name=size, **kw), AblationConfig(), 768, ["primary", "wrist"], grid=(16, 16)
    )
    parts = policy.parameter_breakdown()
    assert parts == {
        "transformer": transformer,
        "action_head": 84_600,
        "proprio": 704,
        "vision_pooling": 693_248,
        "text_pooling": 169_728,
        "temperatures": 2,
    }
    assert sum(p.numel() for p in policy.parameters() if p.requires_grad) == total
    assert policy.token_width == 704


@pytest.mark.parametrize(
    "ablation, width",
    [
        (AblationConfig(name="no_fe", use_fe=False), 640),
        (AblationConfig(name="no_fl", use_fl=False), 576),
        (AblationConfig(name="dfp", fusion="dfp"), 704),
        (AblationConfig(name="dfp_cls", fusion="dfp_cls"), 704),
    ],
)
def test_token_width_follows_parts(ablation, width):
    policy = OtterPolicy(PolicyConfig(name="base"), ablation, 768, ["primary", "wrist"], grid=(16, 16))
    assert policy.token_width == width
    assert policy.transformer.ln_f.normalized_shape == (width,)
    assert "temperatures" not in policy.parameter_breakdown() or ablation.fusion == "otter"

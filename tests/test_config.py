"""Every option of every group composes; schemas reject typos and wrong types."""

from __future__ import annotations

import pytest
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from otter_exp.config import GROUPS, validate
from tests.conftest import CONF


def group_options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


ALL_OPTIONS = [(g, o) for g in GROUPS for o in group_options(g)]
ALIASES = {("ablation", "none"): "otter"}  # the full model's name before issue 14


def test_every_group_has_options():
    for group in GROUPS:
        assert group_options(group), f"conf/{group} has no options"


@pytest.mark.parametrize(("group", "option"), ALL_OPTIONS)
def test_every_option_composes_and_validates(compose, group, option):
    cfg = compose([f"{group}={option}"])
    name = ALIASES.get((group, option), option)
    assert cfg[group].name == name, f"{group}/{option}.yaml must set name: {name}"
    validate(cfg)
    # Resolves fully: no interpolation left dangling, no MISSING value.
    OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)


def test_required_groups_and_options():
    assert {"emb_small", "vitb32", "vitb16", "vitl14"} <= set(group_options("encoder"))
    assert {"base", "large"} <= set(group_options("policy"))
    assert set(group_options("ablation")) >= {
        "otter",
        "dfp",
        "no_fe",
        "no_fl",
        "no_clip_vision",
        "finetune_clip",
        "dfp_cls",
        "xattn",
    }


def widths(p):
    return (p.vision_pool_width, p.text_pool_width, p.proprio_width, p.pool_mlp)


def test_paper_sizes_at_every_scale(compose):
    """policy=base / large are Table 4's models whatever the scale; scale moves context and budgets."""
    cfg = compose(["encoder=vitl14", "policy=large"])
    assert cfg.encoder.model == "ViT-L-14" and cfg.policy.n_layers == 8 and cfg.policy.mlp_dim == 768
    assert widths(cfg.policy) == (64, 32, 64, 512)
    for scale, context in (("cpu", 4), ("paper", 12)):
        base = compose([f"scale={scale}", "policy=base"]).policy
        large = compose([f"scale={scale}", "policy=large"]).policy
        assert (base.name, base.n_layers, base.n_heads, base.mlp_dim) == ("base", 4, 8, 512)
        assert (large.name, large.n_layers, large.n_heads, large.mlp_dim) == ("large", 8, 8, 768)
        assert widths(base) == widths(large) == (64, 32, 64, 512)
        assert base.context == large.context == context


def test_narrow_policies_are_the_cpu_default(compose):
    default = compose([]).policy
    assert default.name == "base_narrow" and default.context == 4
    assert (default.n_layers, default.mlp_dim) == (4, 512) and widths(default) == (32, 16, 32, 128)
    large = compose(["policy=large_narrow"]).policy
    assert (large.n_layers, large.mlp_dim) == (8, 768) and widths(large) == (32, 16, 32, 128)
    # scale=paper selects the paper's base; a policy named on the command line still wins.
    assert compose(["scale=paper"]).policy.name == "base"
    assert compose(["scale=paper", "policy=base_narrow"]).policy.name == "base_narrow"


def test_ablation_switches(compose):
    a = compose(["ablation=no_fe"]).ablation
    assert a.use_fe is False and a.use_fl is True and a.fusion == "otter"
    assert compose(["ablation=finetune_clip"]).ablation.finetune_encoder is True
    assert compose(["ablation=no_clip_vision"]).ablation.vision == "scratch_vit"


def test_typo_key_rejected(compose):
    with pytest.raises(ConfigCompositionException, match="n_layerz"):
        compose(["policy.n_layerz=3"])
    # `+key=` bypasses Hydra's struct mode; validate() still refuses keys outside the schema.
    with pytest.raises(ValueError, match="n_layerz"):
        validate(compose(["+policy.n_layerz=3"]))


def test_wrong_type_rejected(compose):
    with pytest.raises(ConfigCompositionException, match="n_layers"):
        compose(["policy.n_layers=four"])


def test_full_model_is_ablation_otter(compose):
    default = compose([])
    assert default.ablation.name == "otter" and default.ablation.fusion == "otter"
    assert compose(["ablation=none"]).ablation == default.ablation  # the old name, an alias


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("stage=trian", "stage"),
        ("precision=fp8", "precision"),
        ("encoder.readout=cls", "readout"),
        ("encoder.kind=timm", "kind"),
        ("policy.pos_embed=3d", "pos_embed"),
        ("policy.ensemble=max", "ensemble"),
        ("ablation.fusion=concat", "fusion"),
        ("ablation.vision=resnet", "vision"),
        ("ablation.step_input=depth", "step_input"),
        ("eval.video_format=avi", "video_format"),
    ],
)
def test_enumerations_rejected_when_composed(compose, override, message):
    """Enumerations are typed (config.Choice): a value outside one fails at composition, naming the
    key and the allowed values."""
    with pytest.raises(ConfigCompositionException) as e:
        compose([override])
    text = str(e.value) + str(e.value.__cause__)
    assert message in text and "expected one of" in text


def test_enumerations_read_as_strings(compose):
    """Library code compares, formats and hashes the enum values as the strings they were."""
    import json

    cfg = compose(["policy.pos_embed=1d", "ablation=dfp", "stage=summary"])
    assert cfg.policy.pos_embed == "1d" and f"{cfg.ablation.fusion}" == "dfp" and str(cfg.stage) == "summary"
    assert {"dfp": 1}[cfg.ablation.fusion] == 1
    d = OmegaConf.to_container(cfg, resolve=True)
    assert json.loads(json.dumps(d["ablation"]))["fusion"] == "dfp"
    assert "pos_embed: 1d" in OmegaConf.to_yaml(cfg)


def test_named_fields_replace_extra(compose):
    cfg = compose(["data.path=/some/demos", "train.init_from=/some/run"])
    assert cfg.data.path == "/some/demos" and cfg.train.init_from == "/some/run"
    assert "extra" not in cfg and "num_workers" not in cfg.train and "gflops_per_image" not in cfg.encoder


def test_pretraining_mixture_is_a_composed_data_option(compose):
    assert compose([]).pretrain_data is None
    pre = compose(["variant=otter_pre"]).pretrain_data
    direct = compose(["data=pretrain"]).data
    assert pre == direct and pre.embodiment == "mixed"
    validate(compose(["data@pretrain_data=all"]))


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("policy.exec_horizon=20", "exec_horizon"),
        ("device=tpu", "device"),
    ],
)
def test_validate_rejects_bad_values(compose, override, message):
    cfg = compose([override])
    with pytest.raises(ValueError, match=message):
        validate(cfg)

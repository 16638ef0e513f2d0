"""Every sweep file composes for every point of its grid, at both scales."""

from __future__ import annotations

import itertools

import pytest
import yaml
from hydra import compose, initialize_config_dir

from otter_exp.config import register_configs, validate
from tests.conftest import REPO

SWEEPS = sorted((REPO / "sweeps").glob("*.yaml"))


def grid(path):
    params = yaml.safe_load(path.read_text())["hydra"]["sweeper"]["params"]
    keys = list(params)
    values = [str(params[k]).split(",") for k in keys]
    return [[f"{k}={v}" for k, v in zip(keys, combo)] for combo in itertools.product(*values)]


def test_one_file_per_paper_experiment():
    names = {p.stem for p in SWEEPS}
    assert {"single_primitive", "multi_primitive", "encoder_scaling", "extra_ablations"} <= names


@pytest.mark.parametrize("path", SWEEPS, ids=lambda p: p.stem)
def test_sweep_grid_composes(path, monkeypatch):
    monkeypatch.chdir(REPO)  # the sweep files find conf/ through a relative search path
    register_configs()
    points = grid(path)
    assert len(points) >= 3
    seen = set()
    with initialize_config_dir(config_dir=str(REPO / "sweeps"), version_base="1.3"):
        for scale in ("cpu", "paper"):
            for point in points:
                cfg = compose(path.stem, overrides=[*point, f"scale={scale}"])
                validate(cfg)
                assert str(cfg.out_root).startswith("runs/sweeps/")
                seen.add((scale, cfg.variant, cfg.encoder.name, cfg.seed))
    assert len(seen) == 2 * len(points), "grid points collapse onto the same run"


def test_variant_rows_change_the_model(monkeypatch):
    monkeypatch.chdir(REPO)
    register_configs()
    with initialize_config_dir(config_dir=str(REPO / "sweeps"), version_base="1.3"):
        large = compose("single_primitive", overrides=["+variant=otter_l"])
        pre = compose("single_primitive", overrides=["+variant=otter_pre"])
        paper = compose("encoder_scaling", overrides=["+variant=otter", "scale=paper", "encoder=vitb16"])
    assert large.policy.name == "large" and large.ablation.name == "none"
    assert pre.train.pretrain_data == "pretrain"
    assert paper.train.steps == 40000 and paper.encoder.model == "ViT-B-16"


def test_cpu_and_paper_tables_keep_their_rows(monkeypatch):
    """OTTER-L is large_narrow in the CPU-scale sweeps and the paper's large in the paper-scale ones."""
    monkeypatch.chdir(REPO)
    register_configs()
    with initialize_config_dir(config_dir=str(REPO / "sweeps"), version_base="1.3"):
        for name, policies in (("single_primitive", ("base_narrow", "large_narrow")),
                               ("single_primitive_paper", ("base", "large")),
                               ("multi_primitive", ("base_narrow", "large_narrow")),
                               ("multi_primitive_paper", ("base", "large"))):
            rows = {p[0].split("=")[1] for p in grid(REPO / "sweeps" / f"{name}.yaml")}
            large_row = "otter_l_narrow" if "narrow" in policies[1] else "otter_l"
            assert large_row in rows, name
            otter = compose(name, overrides=["+variant=otter"])
            large = compose(name, overrides=[f"+variant={large_row}"])
            assert (otter.policy.name, large.policy.name) == policies, name
            assert large.variant == "otter_l" and otter.policy.context == (12 if "paper" in name else 4)

"""The command line as a user types it."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import REPO


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "otter_exp", *args], cwd=REPO, capture_output=True, text=True, timeout=120
    )


def test_cfg_job_prints_composed_config():
    out = run_cli("encoder=vitl14", "policy=large", "--cfg", "job")
    assert out.returncode == 0, out.stderr
    assert "model: ViT-L-14" in out.stdout
    assert "n_layers: 8" in out.stdout
    # Table 4's OTTER-L at the default scale: the pooled widths are the paper's, not the CPU default's.
    for line in ("name: large", "mlp_dim: 768", "pool_mlp: 512", "vision_pool_width: 64",
                 "text_pool_width: 32", "proprio_width: 64"):
        assert f"  {line}\n" in out.stdout, line


def test_summary_prints_the_paper_counts_without_a_scale():
    for policy, count in (("base", 11790522), ("large", 25516986)):
        out = run_cli("stage=summary", "encoder=vitl14", "encoder.pretrained=none", f"policy={policy}")
        assert out.returncode == 0, out.stderr
        assert f"trainable_params={count}" in out.stdout


def test_unknown_option_names_available_ones():
    out = run_cli("encoder=nope", "--cfg", "job")
    assert out.returncode != 0
    text = out.stdout + out.stderr
    assert "encoder/nope" in text
    for option in ("vitb32", "vitb16", "vitl14", "emb_small"):
        assert option in text
    assert "schema" not in text.split("Available options")[1].split("Config search path")[0]


def test_typo_fails_at_start():
    out = run_cli("policy.n_layerz=3", "--cfg", "job")
    assert out.returncode != 0
    assert "n_layerz" in out.stdout + out.stderr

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

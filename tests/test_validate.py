"""Settings that cannot work fail at start, naming the setting and the fix, before any stage runs."""

from __future__ import annotations

import subprocess
import sys

import pytest

from otter_exp import pipeline
from otter_exp.validate import ConfigError, check_run
from tests.conftest import REPO, TINY
from tests.conftest import compose_config as compose


@pytest.mark.parametrize("override,message", [
    ("train.batch_size=0", "train.batch_size=0 must be >= 1"),
    ("train.log_every=0", "train.log_every=0 must be >= 1"),
    ("train.ckpt_every=0", "train.ckpt_every=0 must be >= 1"),
    ("eval.episodes_per_task=0", "eval.episodes_per_task=0 must be >= 1"),
    ("eval.num_envs=0", "eval.num_envs=0 must be >= 1"),
    ("workers=-1", "workers=-1 must be >= 0"),
    ("eval.exec_horizon=0", "eval.exec_horizon=0 must lie in \\[1, policy.horizon="),
    ("tasks.unseen_suites=[pnp_unsen]",
     "tasks.unseen_suites: unknown suite 'pnp_unsen' \\(did you mean 'pnp_unseen'"),
    ("data.mixture=[{suite: pnp_trian, episodes: 2}]", "data.mixture\\[0\\]: unknown suite 'pnp_trian'"),
    ("data.cameras=[primary,wirst]", "data.cameras: unknown camera 'wirst' \\(did you mean 'wrist'"),
    ("train.cache_precision=fp16", "train.cache_precision=.fp16.: use fp32, bf16 or auto"),
])
def test_bad_settings_fail_before_any_stage(override, message, tmp_path):
    cfg = compose([*TINY, override, f"out_dir={tmp_path / 'run'}", f"data_root={tmp_path / 'data'}"])
    with pytest.raises(ConfigError, match=message):
        pipeline.run(cfg)
    assert not (tmp_path / "run").exists() and not (tmp_path / "data").exists()  # nothing written


def test_batch_size_must_divide_over_the_processes(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "3")
    with pytest.raises(ConfigError, match="not divisible by the 3 processes"):
        check_run(compose([*TINY, "train.batch_size=4"]))


def test_missing_weights_are_found_before_collecting_and_only_for_stages_that_need_them(
        monkeypatch, tmp_path):
    monkeypatch.delenv("OTTER_ALLOW_DOWNLOAD", raising=False)
    empty = f"encoder.cache_dir={tmp_path}"  # no cache to find them in
    with pytest.raises(ConfigError, match="cannot be had offline.*encoder.pretrained=none"):
        check_run(compose(["encoder=vitl14", empty]))
    check_run(compose(["encoder=vitl14", empty, "stage=collect"]))  # collecting needs no encoder
    with pytest.raises(ConfigError, match="no such file"):
        check_run(compose(["encoder=vitb32", "encoder.pretrained=/nonexistent/clip.pt"]))
    check_run(compose(["encoder=vitl14", "encoder.pretrained=none"]))


def test_cli_prints_the_missing_weights_message_alone(tmp_path):
    """The project's own usage line, offline: one short message at once, no traceback."""
    env = {"PATH": "/usr/bin:/bin", "HF_HOME": str(tmp_path / "hf"), "HOME": str(tmp_path),
           "MUJOCO_GL": "egl"}
    p = subprocess.run([sys.executable, "-m", "otter_exp", "encoder=vitl14", "policy=large",
                        f"out_root={tmp_path / 'runs'}", f"data_root={tmp_path / 'data'}"],
                       cwd=REPO, capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 1
    assert "error: pretrained weights for 'ViT-L-14' ('openai') cannot be had offline" in p.stderr
    assert "Traceback" not in p.stderr + p.stdout and "HTTPError" not in p.stderr
    assert not (tmp_path / "runs").exists() and not (tmp_path / "data").exists()

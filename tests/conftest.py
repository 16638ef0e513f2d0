"""Shared fixtures: compose configs through Hydra exactly as the app does."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
# One intra-op thread per process: the tests' tensors are small, and with two cores shared by the
# renderer (and by the 2-process DDP test) two threads per process spin against each other. Measured
# under load here: the trainer tests ran 17x faster. Subprocesses inherit the setting.
os.environ.setdefault("OMP_NUM_THREADS", "1")

torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
# The app on its smallest config: real world and model, random encoder weights.
TINY = ["data=tiny", "train=tiny", "eval=tiny", "tasks=tiny", "encoder.pretrained=none", "device=cpu"]


def compose_config(overrides=(), return_hydra_config=False):
    """overrides -> DictConfig of conf/config.yaml, composed as the app does (``config.compose``)."""
    from otter_exp.config import compose

    return compose(overrides, return_hydra_config=return_hydra_config)


@pytest.fixture
def compose():
    """compose(overrides) -> DictConfig (see ``compose_config``)."""
    return compose_config


@pytest.fixture
def logged(caplog):
    """logged() -> what otter_exp logged at INFO and above since the last call: the lines Hydra's
    logging shows on stdout when the app runs as ``python -m otter_exp``."""
    caplog.set_level(logging.INFO, logger="otter_exp")

    def read() -> str:
        text = caplog.text
        caplog.clear()
        return text

    return read


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """One full tiny run (collect, cache, train, eval), made once per session; its data root is shared
    by the tests that need a trained run (pipeline, analysis)."""
    from otter_exp import pipeline

    root = tmp_path_factory.mktemp("pipe")
    cfg = compose_config([*TINY, f"out_dir={root / 'run'}", f"data_root={root / 'data'}"])
    result = pipeline.run(cfg)
    return root, cfg, result


@pytest.fixture
def small_tmpfs(tmp_path):
    """mount(size) -> a tmpfs of that size, unmounted afterwards; mount.read_only(d) remounts it read-only.
    Real full disks and read-only shares for tests; mounting needs root (skipped otherwise)."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a real full disk needs a small tmpfs, and mounting one needs root")
    mounted = []

    def mount(size: str) -> Path:
        d = tmp_path / f"fs{len(mounted)}"
        d.mkdir()
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)],
                           capture_output=True, text=True)
        if p.returncode:
            pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip()}")
        mounted.append(d)
        return d

    def read_only(d: Path) -> None:
        subprocess.run(["mount", "-o", "remount,ro", str(d)], check=True)

    mount.read_only = read_only
    yield mount
    for d in mounted:
        subprocess.run(["umount", "-l", str(d)], check=False)

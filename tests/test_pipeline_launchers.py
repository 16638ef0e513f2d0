"""Hydra launchers: a joblib multirun and submitit's local executor (the SLURM code path), each
running the app on two configs. The summary stage keeps the jobs cheap while still proving that each
job composed and ran its own config (policy=base and policy=large differ in trainable parameters)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from tests.conftest import CONF


def _multirun(tmp_path, launcher):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(CONF.parent)}
    cmd = [sys.executable, "-m", "otter_exp", "--multirun", f"hydra/launcher={launcher}", "stage=summary",
           "policy=base,large", f"out_root={tmp_path}"]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return p


def _params(text):
    return sorted(int(x) for x in re.findall(r"trainable_params=(\d+)", text))


def test_joblib_multirun(tmp_path):
    p = _multirun(tmp_path, "local")
    found = _params(p.stdout)
    assert len(found) == 2 and found[0] < found[1]
    assert (tmp_path / "multirun" / "multirun.yaml").is_file()


def test_submitit_local_multirun(tmp_path):
    _multirun(tmp_path, "slurm_local")
    logs = list((tmp_path / "multirun" / ".submitit").rglob("*_log.out"))
    assert len(logs) == 2
    found = _params("".join(f.read_text() for f in logs))
    assert len(found) == 2 and found[0] < found[1]

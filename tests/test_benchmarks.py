"""Smoke tests: every benchmark script runs end to end at a tiny size (its numbers are not checked)."""

import subprocess

import pytest
import torch

from benchmarks import (
    bench_collect,
    bench_env,
    bench_inference,
    bench_integrity,
    bench_memory,
    bench_patch_grid,
    bench_rollout,
    bench_store,
    bench_train,
    bench_versions,
)
from benchmarks.common import REPO


@pytest.fixture(autouse=True)
def keep_threads():
    """The benchmarks set torch's thread count; later tests must get the suite's back."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def test_bench_patch_grid_builds_each_grid_and_prices_it():
    rows = bench_patch_grid.main(["--model", "otter-emb-tiny-conv", "--grids", "32/8,32/4", "--repeats", "1",
                                  "--rounds", "1"])
    assert [r["tokens"] for r in rows] == [16, 64]
    assert rows[1]["floor cm"] < rows[0]["floor cm"]  # a finer grid names position more finely
    assert rows[0]["x first (cpu)"] == 1.0 and rows[1]["cpu ms"] > 0
    with pytest.raises(SystemExit, match="power of two"):
        bench_patch_grid.main(["--grids", "96/6"])


def test_bench_patch_grid_can_hold_the_wrist_camera_fixed():
    both = bench_patch_grid.main(["--model", "otter-emb-tiny-conv", "--grids", "64/8,32/8", "--repeats", "3",
                                  "--rounds", "1"])
    one = bench_patch_grid.main(["--model", "otter-emb-tiny-conv", "--grids", "64/8,32/8", "--repeats", "3",
                                 "--rounds", "1", "--wrist", "32/8"])
    assert [r["floor cm"] for r in one] == [r["floor cm"] for r in both]  # the primary camera's floor
    assert one[1]["tokens"] == both[1]["tokens"] == 16


def test_bench_inference():
    rows = bench_inference.main(["--encoders", "emb_tiny", "--batches", "1", "--contexts", "2",
                                 "--threads", "1", "--seconds", "0.01", "--window-encoders", "emb_tiny",
                                 "--no-bf16"])
    assert len(rows) == 1 and float(rows[0]["rope ms"]) > 0 and float(rows[0]["rope transformer cpu ms"]) > 0


def test_bench_versions_against_the_checked_out_commit():
    if subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True).returncode:
        pytest.skip("not a git checkout: no base commit to extract")
    rows = bench_versions.main(["--base", "HEAD", "--encoder", "emb_tiny", "--contexts", "2",
                                "--batches", "1", "--repeats", "2"])
    assert len(rows) == 1 and float(rows[0]["max action diff"]) >= 0
    rows = bench_versions.main(["--base", "HEAD", "--encoder", "emb_tiny", "--train", "--contexts", "2",
                                "--batches", "4", "--repeats", "2"])
    assert len(rows) == 1 and float(rows[0]["after ms"]) > 0
    assert float(rows[0]["max loss diff"]) < 1e-4  # the same weights and batches in both versions


def test_bench_rollout_pool_and_serial_against_raw():
    out = bench_rollout.main(["--envs", "2", "--steps", "2", "--rounds", "1", "--variants", "pool,serial"])
    assert [r["variant"] for r in out["rows"]] == ["raw", "pool", "serial"]
    assert all(float(r["episodes/s"]) > 0 for r in out["rows"])


@pytest.mark.slow
def test_bench_rollout_script():
    bench_rollout.main(["--envs", "2", "--steps", "2", "--rounds", "1"])  # ParallelEnv's workers included


def test_bench_train():
    out = bench_train.main(["--encoder", "emb_tiny", "--steps", "1", "--batch", "4", "--reencode-batch", "2",
                            "--episodes", "2", "--length", "8", "--threads", "1"])
    assert out


def test_bench_store():
    out = bench_store.main(["--encoder", "emb_tiny", "--episodes", "2", "--length", "8", "--batch", "4",
                            "--steps", "1", "--rounds", "1"])
    assert [r["what"] for r in out["rows"]] == ["cache gather", "pixels gather", "batch (cache)",
                                                "batch (pixels)"]
    assert all(float(r["new ms"]) > 0 for r in out["rows"])


def test_bench_env_layers():
    """Every row of bench_env but ParallelEnv's (its worker processes take ~30 s to spawn: the slow
    test below runs the whole script)."""
    for rate in (bench_env.bench_core("pnp_train", 4, 16, render=True),
                 bench_env.bench_torchrl("pnp_train", 4, 16),
                 bench_env.bench_batched("pnp_train", 4, 16, parallel=False),
                 bench_env.bench_collector("pnp_train", 8, 16)):
        assert rate > 0


def test_bench_integrity(capsys):
    bench_integrity.main(["--mib", "1", "--repeats", "1"])
    assert "cheap stamp" in capsys.readouterr().out


@pytest.mark.slow
def test_bench_env_script():
    bench_env.main(["--steps", "8", "--image-size", "16"])


@pytest.mark.slow
def test_bench_memory_script():
    assert bench_memory.main(["--sizes", "2"])


def test_bench_collect_compares_the_same_attempts():
    out = bench_collect.main(["--episodes", "2", "--image-size", "16"])
    assert out["ratio"] > 0 and out["steps"] > 0 and 0 <= out["kept"] <= 2

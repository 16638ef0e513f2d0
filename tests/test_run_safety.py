"""A run is never corrupted by another command: a second process on a busy run directory is refused,
evaluations with other settings write their own results, SIGTERM in eval is a resumable preemption,
and a read-only data_root with complete products is usable."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from otter_exp import pipeline
from otter_exp.evaluation.results import EVAL_DIR, INDEX, find_eval, read_index
from otter_exp.factories import make_env_factory
from otter_exp.runtime.locks import LockHeld
from tests.conftest import TINY
from tests.conftest import compose_config as compose
from tests.test_locks import HOLD


def _files(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture
def run_copy(tiny_run, tmp_path):
    """A copy of the session's trained, evaluated tiny run, and its overrides for stage=eval."""
    root, _, _ = tiny_run
    run = tmp_path / "run"
    shutil.copytree(root / "run", run)
    return run, [*TINY, f"out_dir={run}", f"data_root={root / 'data'}", "stage=eval"]


def test_a_second_command_on_a_busy_run_is_refused_and_writes_nothing(run_copy, logged):
    run, over = run_copy
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(run)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = _files(run)
        with pytest.raises(LockHeld, match=f"run directory {run} is in use by pid {holder.pid} on "):
            pipeline.run(compose(over))
        assert _files(run) == before  # its status, config and products untouched
    finally:
        holder.kill()
        holder.wait()
    pipeline.run(compose(over))  # the holder is gone: its lock is taken over
    out = logged()
    assert f"left by pid {holder.pid}" in out and "eval: reusing" in out


def test_another_eval_setting_writes_its_own_results_and_sigterm_in_it_is_a_resumable_preemption(
        run_copy, logged):
    """Other suites are another evaluation of the same trained run (not "a different run"): its own
    folder, nothing of the first overwritten. SIGTERM while it runs: status "preempted", the rerun
    resumes it."""
    from analysis.runs import load_runs
    from otter_exp.evaluation.evaluator import EvalPreempted

    run, over = run_copy
    first = find_eval(run)
    before, identity = _files(first), (run / "run.json").read_bytes()
    cfg = compose([*over, "tasks.unseen_suites=[]"])  # 10 episodes, 2 per wave
    real = make_env_factory(cfg)

    def make_env(suite, n):
        os.kill(os.getpid(), signal.SIGTERM)  # the job is preempted while its first wave runs
        return real(suite, n)

    with pytest.raises(EvalPreempted, match="after 2 of 10 episodes"):
        pipeline.run(cfg, make_env=make_env)
    assert json.loads((run / "status.json").read_text())["state"] == "preempted"
    (entry,) = [e for e in read_index(run)["evaluations"].values() if e["state"] != "done"]
    assert entry["state"] == "preempted" and entry["episodes"] == 2
    logged()
    pipeline.run(cfg)
    assert "resuming, 2 of 10 episodes already done" in logged()
    assert json.loads((run / "status.json").read_text())["state"] == "done"

    second = find_eval(run)
    assert second != first and second.parent == run / EVAL_DIR
    assert _files(first) == before and (run / "run.json").read_bytes() == identity
    assert set(json.loads((second / "results.json").read_text())["success"]) == {"train"}
    index = read_index(run)
    assert index["latest"] == second.name and set(index["evaluations"]) == {first.name, second.name}
    assert index["evaluations"][second.name]["unseen_suites"] == []
    # Readers take the latest by default, any other by its folder; the row shows what was evaluated.
    runs = load_runs(run.parent)
    assert runs.runs.loc[0, "tasks.unseen_suites"] == "[]" and set(runs.episodes["split"]) == {"train"}
    assert set(load_runs(run.parent, first.name).episodes["split"]) == {"train", "unseen"}
    # The first setting again: its own folder is reused and becomes the latest.
    logged()
    pipeline.run(compose(over))
    assert f"eval: reusing {first}" in logged() and find_eval(run) == first


def test_an_evaluation_of_the_old_layout_is_read_then_adopted(run_copy, logged):
    run, over = run_copy
    ev = find_eval(run)
    kept = _files(ev)
    for name in ("episodes.csv", "summary.csv", "eval_key.json"):
        os.replace(ev / name, run / EVAL_DIR / name)
    os.replace(ev / "results.json", run / "results.json")
    shutil.rmtree(ev)
    (run / EVAL_DIR / INDEX).unlink()
    assert find_eval(run) == run / EVAL_DIR  # the old layout is still read
    logged()
    pipeline.run(compose(over))
    out = logged()
    assert "moved the earlier evaluation" in out and "eval: reusing" in out  # not evaluated again
    assert find_eval(run) == ev and _files(ev) == kept and not (run / "results.json").exists()


def test_a_read_only_data_root_with_complete_products_is_usable(tiny_run, small_tmpfs, tmp_path):
    root, _, _ = tiny_run
    products = json.loads((root / "run" / "products.json").read_text())
    share = small_tmpfs("256m")
    for kind in ("collect", "cache"):
        src = Path(products[kind]["path"])
        shutil.copytree(src, share / src.relative_to(root / "data"))
    small_tmpfs.read_only(share)
    with pytest.raises(OSError):
        (share / "probe").write_text("x")
    run = tmp_path / "ro_run"
    pipeline.run(compose([*TINY, f"out_dir={run}", f"data_root={share}", "stage=train"]))
    assert json.loads((run / "status.json").read_text())["state"] == "partial"
    assert json.loads((run / "products.json").read_text())["cache"]["path"].startswith(str(share))

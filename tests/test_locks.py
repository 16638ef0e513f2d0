"""Run and product locks: a live holder is named and refused (or waited for), a dead one's lock is taken
over, and checkpoint pruning leaves other processes' temporary folders alone."""

from __future__ import annotations

import errno
import fcntl
import json
import socket
import subprocess
import sys
import threading

import pytest

from otter_exp.runtime import locks
from otter_exp.runtime.locks import FileLock, Holder, LockHeld

HOLD = ("import sys, time; from otter_exp.runtime.locks import run_lock; "
        "lock = run_lock(sys.argv[1], log=lambda *_: None); print('locked', flush=True); time.sleep(60)")


@pytest.fixture
def holder(tmp_path):
    """Another live process holding the run lock of tmp_path/run."""
    run = tmp_path / "run"
    run.mkdir()
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(run)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "locked"
    yield run, p
    p.kill()
    p.wait()


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_live_holder_is_refused_by_name_then_its_lock_is_taken_over_when_it_dies(holder):
    run, p = holder
    with pytest.raises(LockHeld) as err:
        locks.run_lock(run, log=lambda *_: None)
    msg = str(err.value)
    assert f"pid {p.pid} on {socket.gethostname()}" in msg and "started" in msg and "command" in msg
    assert err.value.holder.pid == p.pid
    p.kill()  # killed: no clean-up ran, its holder record is still in the file
    p.wait()
    assert json.loads((run / locks.RUN_LOCK).read_text())["pid"] == p.pid
    said = []
    with locks.run_lock(run, log=said.append) as lock:
        assert lock.took_over.pid == p.pid and "which is gone" in said[0]
        assert json.loads((run / locks.RUN_LOCK).read_text())["pid"] != p.pid
    assert not (run / locks.RUN_LOCK).exists()  # released: no lock file left


def test_a_product_build_waits_for_the_holder(tmp_path):
    product = tmp_path / "demos-x"
    first = locks.product_lock(product, log=lambda *_: None)
    said, got = [], []

    def second():
        with FileLock(tmp_path / ".demos-x.lock", "the build", log=said.append, poll=0.05).acquire(wait=True):
            got.append(True)

    t = threading.Thread(target=second)
    t.start()
    while not said:  # the waiter says whom it waits for before it gets the lock
        t.join(0.05)
    assert not got and "waiting for pid" in said[0]
    first.release()
    t.join(10)
    assert got == [True]


def test_without_flock_the_file_is_the_lock_and_a_dead_pid_is_stale(tmp_path, monkeypatch):
    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "no locks on this filesystem")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    path = tmp_path / "x.lock"
    dead = Holder(_dead_pid(), socket.gethostname(), 0.0, "old")
    path.write_text(json.dumps(dead.__dict__))
    lock = FileLock(path, "x", log=lambda *_: None).acquire(wait=False)
    assert lock.took_over.pid == dead.pid
    # Held now (by this process's record): another acquirer is refused, naming it.
    with pytest.raises(LockHeld, match=f"pid {lock.holder.pid}"):
        FileLock(path, "x", log=lambda *_: None).acquire(wait=False)
    lock.release()
    assert not path.exists()
    # A holder on another host cannot be checked: never taken over.
    path.write_text(json.dumps(Holder(dead.pid, "elsewhere", 0.0, "old").__dict__))
    with pytest.raises(LockHeld, match="on elsewhere"):
        FileLock(path, "x", log=lambda *_: None).acquire(wait=False)


def test_pruning_removes_only_own_or_dead_writers_temp_folders(tmp_path):
    from otter_exp.runtime.checkpoint import LATEST, STATE, _prune

    (tmp_path / "step_0000002").mkdir()
    (tmp_path / "step_0000002" / STATE).write_text(json.dumps({"final": False}))
    (tmp_path / LATEST).write_text(json.dumps({"dir": "step_0000002"}))
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    host = socket.gethostname()
    try:
        names = {"live": f".tmp-step_0000004-{host}-{live.pid}",
                 "dead": f".tmp-step_0000004-{host}-{_dead_pid()}",
                 "other_host": f".tmp-step_0000004-elsewhere-{live.pid}"}
        for n in names.values():
            (tmp_path / n).mkdir()
        _prune(tmp_path, keep=2)
        left = {p.name for p in tmp_path.glob(".tmp-*")}
        assert left == {names["live"], names["other_host"]}
    finally:
        live.kill()
        live.wait()

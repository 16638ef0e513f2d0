"""A run's bookkeeping: what each stage made (``products.json``), what state the run is in
(``status.json``), how long each stage took, and the run directory's lock. Only rank 0 writes.

Why files: analysis lists failed or preempted runs instead of averaging them (``status.json``), and a
rerun whose dataset or cache no longer has the recorded content hash is refused instead of continuing
a run on other data (``products.json``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
import traceback
from pathlib import Path
from typing import Any

from otter_exp.runtime.appfiles import read_json
from otter_exp.runtime.distributed import DistInfo
from otter_exp.runtime.rundir import atomic_write_text, resolve_run_dir

PRODUCTS = "products.json"
STATUS = "status.json"

log = logging.getLogger(__name__)


class PipelineError(RuntimeError):
    """A stage cannot run as configured (missing product, mismatching product)."""


class Products:
    """products.json: what each stage made, under which key and content hash (rank 0 writes)."""

    def __init__(self, run_dir: Path, write: bool):
        self.path, self.write = run_dir / PRODUCTS, write
        self.data = read_json(self.path, "remove it and rerun: every product is verified again and "
                              "recorded anew", default={})

    def get(self, stage: str) -> dict:
        return self.data.get(stage, {})

    def set(self, stage: str, record: dict) -> None:
        self.data[stage] = record
        if self.write:
            atomic_write_text(self.path, json.dumps(self.data, indent=1, sort_keys=True))

    def require_same(self, stage: str, field: str, value: Any, what: str) -> None:
        old = self.get(stage).get(field)
        if old is not None and old != value:
            raise PipelineError(
                f"this run was built on {what} {old!r}, the config now gives {value!r}; a run cannot "
                "continue on other inputs: choose another out_dir (or remove the run directory)"
            )


def write_status(run_dir: Path, write: bool, state: str, **kw) -> None:
    """status.json: running, partial, done, failed (with the error), preempted; ``kw`` adds fields."""
    if write:
        atomic_write_text(run_dir / STATUS, json.dumps({"state": state, "time": time.time(), **kw}, indent=1))


def write_failed_status(run_dir: Path, write: bool, stage: str, e: BaseException, **kw) -> None:
    """status "failed" with the reason; never raises, so that the first error is the one reported
    (on a full disk even status.json may not be writable: then a short record is written in place)."""
    error = f"{type(e).__name__}: {e}"
    try:
        write_status(run_dir, write, "failed", stage=stage, error=error,
                     traceback=traceback.format_exc(limit=8), **kw)
    except OSError:
        try:
            with open(run_dir / STATUS, "r+") as f:  # the blocks of the "running" record are reused
                f.truncate(0)
                f.write(json.dumps({"state": "failed", "time": time.time(), "stage": stage,
                                    "error": error[:1000]}))
        except OSError as e2:
            log.error("run: could not record status failed in %s: %s", run_dir / STATUS, e2)


def earlier_seconds(run_dir: Path) -> list[dict]:
    """Stage seconds of the earlier calls on this run (oldest first), from its status.json: a rerun
    that resumes reuses the finished stages in ~0 s, and without these the time they took is lost."""
    try:
        prev = json.loads((Path(run_dir) / STATUS).read_text())
    except (OSError, ValueError):
        return []
    calls = [c for c in prev.get("earlier_calls", []) if isinstance(c, dict)]
    return calls + ([prev["seconds"]] if isinstance(prev.get("seconds"), dict) else [])


class StageClock:
    """Wall seconds per stage of this call (logged, and kept in status.json as ``seconds``; the
    earlier calls' stay under ``earlier_calls``)."""

    def __init__(self, earlier: list[dict] | None = None, on_stage=None):
        self.seconds: dict[str, float] = {}
        self.earlier = list(earlier or [])
        self.on_stage = on_stage  # after each stage: status.json keeps the times of a call a crash ends

    @contextlib.contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = round(time.perf_counter() - t0, 1)
        if self.on_stage is not None:
            self.on_stage()


@contextlib.contextmanager
def holding_run_lock(cfg, dist: DistInfo):
    """Rank 0 holds the run directory's lock for the whole call; a second process on it is refused,
    naming the holder, before it writes anything (its status included)."""
    if not dist.is_main:
        yield
        return
    from otter_exp.runtime.locks import run_lock

    run_dir = resolve_run_dir(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    with run_lock(run_dir):
        yield

"""Writing a demo dataset: ``DatasetWriter`` streams every episode straight into the final leaf files
of a hidden staging directory (no copy at the end), hashing the bytes as they go, and renames the
directory into place only once the manifest with ``complete: true`` is written: an interrupted
collection leaves at most a staging directory, which never loads."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import time
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from otter_exp import geometry
from otter_exp.data.format import (
    EPISODE_COLUMNS,
    EPISODES,
    FORMAT_VERSION,
    MANIFEST,
    STAGING_PREFIX,
    STAT_KEYS,
    STATE_KEY,
    STATS,
    TD_DIR,
    VEC_DIM,
    blake2b,
    combine_digests,
    leaf_shapes,
    step_keys,
)
from otter_exp.data.reader import DemoDataset
from otter_exp.data.store import key_name, leaf_file, seal_store
from otter_exp.runtime.integrity import hasher

_CAMERA_RE = re.compile(r"^[A-Za-z0-9_]+$")


class _RunningStats:
    """Per-dimension count / sum / sum of squares / min / max in float64: exact enough, O(D) memory."""

    def __init__(self, dim: int):
        self.n = 0
        self.s = np.zeros(dim)
        self.ss = np.zeros(dim)
        self.lo = np.full(dim, np.inf)
        self.hi = np.full(dim, -np.inf)

    def update(self, x: np.ndarray) -> None:  # x: (T, D)
        x = x.astype(np.float64)
        self.n += x.shape[0]
        self.s += x.sum(0)
        self.ss += (x * x).sum(0)
        self.lo = np.minimum(self.lo, x.min(0))
        self.hi = np.maximum(self.hi, x.max(0))

    def as_dict(self) -> dict[str, list[float]]:
        mean = self.s / max(self.n, 1)
        var = np.maximum(self.ss / max(self.n, 1) - mean * mean, 0.0)
        return {
            "mean": mean.tolist(), "std": np.sqrt(var).tolist(),
            "min": self.lo.tolist(), "max": self.hi.tolist(), "count": int(self.n),
        }


def _as_numpy(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    if not isinstance(x, np.ndarray):
        x = np.asarray(x)
    return x


class DatasetWriter:
    """Streams episodes into a staging directory; ``finalize()`` makes it a dataset, atomically.

    Use as a context manager: an exception inside the ``with`` block removes the staging directory,
    so nothing that looks like a dataset is left behind. An episode is a dict::

        {"pixels": {cam: uint8 (T, H, W, 3)}, "proprio": (T, 10), "action": (T, 10),
         "target": (T, 10) (optional: derived from proprio and action when absent),
         "task": str, "suite": str, "instruction": str, "score": float, "success": bool,
         "attempts": int (optional, 1), "seed": int (optional, -1)}
    """

    def __init__(
        self,
        path: str | Path,
        *,
        cameras: Iterable[str],
        image_size: int,
        meta: Mapping[str, Any] | None = None,
        tasks: Iterable[str] | None = None,
    ):
        self.path = Path(path)
        self.cameras = sorted(cameras)
        if not self.cameras:
            raise ValueError("a dataset needs at least one camera")
        for c in self.cameras:
            if not _CAMERA_RE.match(c):
                raise ValueError(f"camera name {c!r} must match {_CAMERA_RE.pattern}")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"duplicate camera names in {self.cameras}")
        self.image_size = int(image_size)
        if self.image_size <= 0:
            raise ValueError(f"image_size must be positive, got {image_size}")
        self.meta = dict(meta or {})
        reserved = {"format_version", "complete", "content_hash", "n_episodes", "n_steps", "cameras",
                    "image_size", "tasks", "state_dim", "key_digests", "stats_digest"}
        clash = reserved & set(self.meta)
        if clash:
            raise ValueError(f"meta may not set writer-owned manifest fields: {sorted(clash)}")
        # Task ids index this list; a fixed vocabulary (all tasks of the mixture) keeps ids stable
        # across datasets of the same suites, new names are appended in order of appearance.
        self.tasks: list[str] = list(dict.fromkeys(tasks or []))
        self.keys = step_keys(self.cameras)
        self.state_dim: int | None = None  # set by the first episode (0: the episodes carry no state)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.staging = self.path.parent / f"{STAGING_PREFIX}{self.path.name}-{uuid.uuid4().hex[:8]}"
        self.staging.mkdir()
        self._files: dict[str, Any] = {}
        self._hash = {key_name(k): hasher("blake2b") for k in self.keys}
        try:
            for k in self.keys:
                f = leaf_file(self.staging / TD_DIR, k)
                f.parent.mkdir(parents=True, exist_ok=True)
                self._files[key_name(k)] = open(f, "wb")  # closed in finalize() or abort()
        except BaseException:
            self.abort()
            raise
        self._stats = {k: _RunningStats(VEC_DIM) for k in STAT_KEYS}
        self._rows: list[dict[str, Any]] = []
        self.n_steps = 0
        self._done = False
        self._t0 = time.time()

    # -- context manager: abort on error ------------------------------------------------------
    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None or not self._done:
            self.abort()

    @property
    def n_episodes(self) -> int:
        return len(self._rows)

    def _task_id(self, name: str) -> int:
        if name not in self.tasks:
            self.tasks.append(name)
        return self.tasks.index(name)

    def _check_episode(self, ep: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Validate shapes and dtypes, return the per-step arrays."""
        for field in ("pixels", "proprio", "action", "task", "suite", "instruction", "score", "success"):
            if field not in ep:
                raise KeyError(f"episode dict lacks {field!r}; it has {sorted(ep)}")
        proprio = _as_numpy(ep["proprio"]).astype(np.float32)
        action = _as_numpy(ep["action"]).astype(np.float32)
        t = proprio.shape[0] if proprio.ndim == 2 else -1
        if t < 1:
            raise ValueError(f"an episode needs at least one step; proprio has shape {proprio.shape}")
        for name, arr in (("proprio", proprio), ("action", action)):
            if arr.shape != (t, VEC_DIM):
                raise ValueError(f"{name} must be ({t}, {VEC_DIM}), got {arr.shape}")
        if "target" in ep and ep["target"] is not None:
            target = _as_numpy(ep["target"]).astype(np.float32)
            if target.shape != (t, VEC_DIM):
                raise ValueError(f"target must be ({t}, {VEC_DIM}), got {target.shape}")
        else:
            target = geometry.absolute_target(proprio.astype(np.float64), action.astype(np.float64))
            target = target.astype(np.float32)
        out = {"proprio": proprio, "action": action, "target": target}
        state = ep.get(STATE_KEY)
        dim = 0 if state is None else int(np.shape(state)[-1])
        if self.state_dim is not None and dim != self.state_dim:
            raise ValueError(f"episode state has width {dim}, earlier episodes {self.state_dim}")
        if state is not None:
            state = _as_numpy(state).astype(np.float32)
            if state.shape != (t, dim):
                raise ValueError(f"state must be ({t}, S), got {state.shape}")
            out[STATE_KEY] = state
        for name, arr in out.items():
            if not np.isfinite(arr).all():
                raise ValueError(f"{name} of task {ep['task']!r} contains NaN or inf")
        pix = ep["pixels"]
        if set(pix) != set(self.cameras):
            raise ValueError(f"episode cameras {sorted(pix)} differ from the dataset's {self.cameras}")
        hw = (self.image_size, self.image_size, 3)
        for cam in self.cameras:
            img = _as_numpy(pix[cam])
            if img.dtype != np.uint8 or img.shape != (t, *hw):
                raise ValueError(f"pixels/{cam} must be uint8 ({t}, {hw[0]}, {hw[1]}, 3), "
                                 f"got {img.dtype} {img.shape}")
            out[f"pixels/{cam}"] = np.ascontiguousarray(img)
        return out

    def add_episode(self, ep: Mapping[str, Any]) -> int:
        """Append one episode; returns its index."""
        if self._done:
            raise RuntimeError("writer already finalized or aborted")
        arrays = self._check_episode(ep)
        if self.state_dim is None:
            self._open_state(arrays[STATE_KEY].shape[1] if STATE_KEY in arrays else 0)
        t = arrays["proprio"].shape[0]
        e = self.n_episodes
        tid = self._task_id(str(ep["task"]))
        arrays["episode"] = np.full(t, e, dtype=np.int64)
        arrays["step"] = np.arange(t, dtype=np.int64)
        arrays["task_id"] = np.full(t, tid, dtype=np.int64)
        for name, arr in arrays.items():
            buf = np.ascontiguousarray(arr).tobytes()
            self._files[name].write(buf)
            self._hash[name].update(buf)
        for k in STAT_KEYS:
            self._stats[k].update(arrays[k])
        self._rows.append({
            "episode": e, "task": str(ep["task"]), "task_id": tid, "suite": str(ep["suite"]),
            "instruction": str(ep["instruction"]), "start": self.n_steps, "length": t,
            "score": float(ep["score"]), "success": bool(ep["success"]),
            "attempts": int(ep.get("attempts", 1)), "seed": int(ep.get("seed", -1)),
            "success_step": int(ep.get("success_step", -1)),  # step whose action completed the task
        })
        self.n_steps += t
        return e

    def _open_state(self, dim: int) -> None:
        """The first episode decides whether the dataset stores a state (and its width)."""
        self.state_dim = dim
        if dim:
            self.keys = step_keys(self.cameras, dim)
            f = leaf_file(self.staging / TD_DIR, STATE_KEY)
            self._files[STATE_KEY] = open(f, "wb")
            self._hash[STATE_KEY] = hasher("blake2b")

    def abort(self) -> None:
        """Close files and remove the staging directory. Safe to call twice, and never raises: on a
        full disk closing a file fails its flush again, which must not hide the first error."""
        for f in self._files.values():
            if not f.closed:
                try:
                    f.close()
                except OSError:
                    pass  # the descriptor is closed all the same
        shutil.rmtree(self.staging, ignore_errors=True)
        self._done = True

    def finalize(self, extra: Mapping[str, Any] | None = None) -> DemoDataset:
        """Write table, stats and manifest, then move the directory into place (replacing any old one)."""
        if self._done:
            raise RuntimeError("writer already finalized or aborted")
        if self.n_episodes == 0:
            raise ValueError("refusing to write a dataset with no episodes")
        for f in self._files.values():
            f.flush()
            os.fsync(f.fileno())
            f.close()
        shapes = leaf_shapes({"n_steps": self.n_steps, "image_size": self.image_size,
                              "cameras": self.cameras, "state_dim": self.state_dim or 0})
        seal_store(self.staging / TD_DIR, {k: shapes[key_name(k)] for k in self.keys}, (self.n_steps,))

        table = pd.DataFrame(self._rows, columns=list(EPISODE_COLUMNS))
        csv_bytes = table.to_csv(index=False, quoting=csv.QUOTE_NONNUMERIC).encode()
        (self.staging / EPISODES).write_bytes(csv_bytes)
        stats = {k: st.as_dict() for k, st in self._stats.items()}
        stats_bytes = json.dumps(stats, indent=1).encode()
        (self.staging / STATS).write_bytes(stats_bytes)
        digests = {name: h.hexdigest() for name, h in self._hash.items()}
        manifest = {
            "format_version": FORMAT_VERSION,
            **self.meta,
            "n_episodes": self.n_episodes,
            "n_steps": self.n_steps,
            "image_size": self.image_size,
            "cameras": self.cameras,
            "state_dim": int(self.state_dim or 0),
            "tasks": self.tasks,
            "expert_success_kept": int(table["success"].sum()),
            "attempts": int(table["attempts"].sum()),
            "write_seconds": round(time.time() - self._t0, 3),
            **dict(extra or {}),
            "key_digests": digests,
            "content_hash": combine_digests(digests, csv_bytes),
            "stats_digest": blake2b(stats_bytes),
            "complete": True,
        }
        _write_json_durable(self.staging / MANIFEST, manifest)
        _replace_dir(self.staging, self.path)
        self._done = True
        ds = DemoDataset.open(self.path)
        ds.verified = True  # every byte was hashed as it was written
        return ds


def _write_json_durable(path: Path, obj: Any) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=1)
        f.flush()
        os.fsync(f.fileno())


def _replace_dir(src: Path, dst: Path) -> None:
    """Move ``src`` to ``dst``; an existing ``dst`` is first renamed aside, then removed."""
    old = None
    if dst.exists():
        old = dst.parent / f"{STAGING_PREFIX}{dst.name}-old-{uuid.uuid4().hex[:8]}"
        os.replace(dst, old)
    os.replace(src, dst)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)

"""On-disk demo dataset: a memory-mapped TensorDict, an episode table, normalisation stats, a manifest.

Layout of one dataset directory::

    <dir>/td/            TensorDict memmap (tensordict's own meta.json + one .memmap file per key)
    <dir>/episodes.csv   one row per episode: task, suite, instruction, start, length, expert score ...
    <dir>/stats.json     per-dimension mean / std / min / max / count of proprio, action and target
                     (population std over all steps; 0 for a constant dimension: add an epsilon)
    <dir>/manifest.json  what was collected and how, a content hash, and ``complete: true``

Per-step keys of ``td`` (N steps over all episodes, episodes stored back to back):
``("pixels", cam)`` uint8 (N, H, W, 3) per camera; ``proprio``, ``action``, ``target`` float32 (N, 10);
``episode``, ``step``, ``task_id`` int64 (N,); ``state`` float32 (N, S) when the episodes carry the
env's privileged state (``manifest["state_dim"]`` = S, 0 or absent: none; an older dataset loads
without it, and the oracle-state policy refuses it). ``action`` is the env action (delta of the target in the
current ee frame, absolute gripper); ``target`` is the absolute target pose + gripper of that same
action, so that a window sampler can label an H-step chunk relative to the *current* pose as
``geometry.delta_action(proprio[t], target[t + i])``.

The writer streams every episode straight into the final ``.memmap`` files of a hidden staging
directory (no copy at the end) and renames the directory into place only once the manifest with
``complete: true`` has been written: an interrupted collection leaves at most a staging directory,
which never loads.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shutil
import time
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from tensordict import MemoryMappedTensor, TensorDict

from otter_exp import geometry
from otter_exp.runtime.integrity import IntegrityError, check_digests, hasher

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
EPISODES = "episodes.csv"
STATS = "stats.json"
TD_DIR = "td"
STAGING_PREFIX = ".staging-"

VEC_DIM = 10
VEC_KEYS = ("proprio", "action", "target")  # float32 (N, 10)
INDEX_KEYS = ("episode", "step", "task_id")  # int64 (N,)
STATE_KEY = "state"  # float32 (N, S), optional: the privileged task state (envs.state)
STAT_KEYS = VEC_KEYS
EPISODE_COLUMNS = (
    "episode", "task", "task_id", "suite", "instruction", "start", "length", "score", "success",
    "attempts", "seed", "success_step",
)
_CAMERA_RE = re.compile(r"^[A-Za-z0-9_]+$")


class DatasetError(RuntimeError):
    """A dataset directory that cannot be used as asked: missing, incomplete or mismatching."""


class DamagedDatasetError(DatasetError, IntegrityError):
    """A file's bytes differ from the digest the writer recorded in the manifest."""


class IncompleteDatasetError(DatasetError):
    """No manifest, or a manifest without ``complete: true`` (an interrupted or foreign write)."""


class DatasetMismatchError(DatasetError):
    """The manifest differs from what the caller expects; ``fields`` names the differing fields."""

    def __init__(self, path: Path, diffs: dict[str, tuple[Any, Any]]):
        self.path = Path(path)
        self.fields = sorted(diffs)
        lines = [f"  {k}: found {found!r}, expected {want!r}" for k, (found, want) in sorted(diffs.items())]
        hint = ""
        if "post_success_steps" in diffs:
            found, want = diffs["post_success_steps"]
            hint = (f"\n  it was recorded with post_success_steps={found} (frames after success), the config "
                    f"asks for data.post_success_steps={want}: recollect it (drop the dataset setting) "
                    "or set data.post_success_steps to what it holds")
        super().__init__(f"dataset {path} does not match ({', '.join(self.fields)}):\n" + "\n".join(lines)
                         + hint)


def step_keys(cameras: Iterable[str], state_dim: int = 0) -> list[tuple[str, ...] | str]:
    """Every per-step key of a dataset with these cameras (and a state of this width), in storage order."""
    state = [STATE_KEY] if state_dim else []
    return [("pixels", c) for c in sorted(cameras)] + list(VEC_KEYS) + state + list(INDEX_KEYS)


def _key_file(root: Path, key: tuple[str, ...] | str) -> Path:
    """Where tensordict's ``memmap_`` stores this key under ``root`` (plain keys need no encoding)."""
    parts = (key,) if isinstance(key, str) else key
    return root.joinpath(*parts[:-1], f"{parts[-1]}.memmap")


def _key_name(key: tuple[str, ...] | str) -> str:
    return key if isinstance(key, str) else "/".join(key)


# ----------------------------------------------------------------------------------------------
# Running statistics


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


def _blake2b(data: bytes) -> str:
    h = hasher("blake2b")
    h.update(data)
    return h.hexdigest()


def _combine_digests(digests: Mapping[str, str], episodes_csv: bytes) -> str:
    h = hasher("blake2b")
    for name in sorted(digests):
        h.update(f"{name}={digests[name]};".encode())
    h.update(_blake2b(episodes_csv).encode())
    return h.hexdigest()


# ----------------------------------------------------------------------------------------------
# Writer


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
        self._hash = {_key_name(k): hasher("blake2b") for k in self.keys}
        try:
            for k in self.keys:
                f = _key_file(self.staging / TD_DIR, k)
                f.parent.mkdir(parents=True, exist_ok=True)
                self._files[_key_name(k)] = open(f, "wb")  # closed in finalize() or abort()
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
            f = _key_file(self.staging / TD_DIR, STATE_KEY)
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
        n, s = self.n_steps, self.image_size
        shapes = {_key_name(("pixels", c)): ((n, s, s, 3), torch.uint8) for c in self.cameras}
        shapes.update({k: ((n, VEC_DIM), torch.float32) for k in VEC_KEYS})
        shapes.update({k: ((n,), torch.int64) for k in INDEX_KEYS})
        if self.state_dim:
            shapes[STATE_KEY] = ((n, self.state_dim), torch.float32)
        td_root = self.staging / TD_DIR
        leaves = {}
        for k in self.keys:
            shape, dtype = shapes[_key_name(k)]
            leaves[k] = MemoryMappedTensor.from_filename(_key_file(td_root, k), dtype, shape)
        td = TensorDict(leaves, batch_size=[n])
        # Same filenames as the leaves already have: tensordict writes only its meta.json, no copy.
        td.memmap_(td_root)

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
            "n_steps": n,
            "image_size": s,
            "cameras": self.cameras,
            "state_dim": int(self.state_dim or 0),
            "tasks": self.tasks,
            "expert_success_kept": int(table["success"].sum()),
            "attempts": int(table["attempts"].sum()),
            "write_seconds": round(time.time() - self._t0, 3),
            **dict(extra or {}),
            "key_digests": digests,
            "content_hash": _combine_digests(digests, csv_bytes),
            "stats_digest": _blake2b(stats_bytes),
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


# ----------------------------------------------------------------------------------------------
# Reader


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The manifest of a dataset directory; raises IncompleteDatasetError if absent or incomplete."""
    path = Path(path)
    f = path / MANIFEST
    if not f.is_file():
        raise IncompleteDatasetError(f"{path} has no {MANIFEST}: not a dataset, or its collection was "
                                     "interrupted")
    try:
        manifest = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise IncompleteDatasetError(f"{f} is not valid JSON ({e}); delete the directory, recollect") from e
    if manifest.get("complete") is not True:
        raise IncompleteDatasetError(f"{path} is marked incomplete; delete it and recollect")
    return manifest


def manifest_diffs(manifest: Mapping[str, Any], expect: Mapping[str, Any]) -> dict[str, tuple[Any, Any]]:
    """Fields whose values differ between a manifest and an expectation (JSON-normalised)."""
    norm = lambda v: json.loads(json.dumps(v))
    want = {"format_version": FORMAT_VERSION, **{k: norm(v) for k, v in expect.items()}}
    return {k: (manifest.get(k, "<absent>"), v) for k, v in want.items() if manifest.get(k, "<absent>") != v}


def _private_map(leaf: MemoryMappedTensor) -> MemoryMappedTensor:
    """A copy-on-write mapping of a memmap leaf: pages load lazily, writes never reach the file."""
    shape = leaf.shape
    t = torch.from_file(str(leaf.filename), shared=False, dtype=leaf.dtype, size=math.prod(shape))
    out = MemoryMappedTensor(t.view(shape))
    # Keep the filename, so that pickling (DataLoader workers) reopens the file instead of copying.
    out.filename = leaf.filename
    out.parent_shape = torch.Size(shape)
    out.index = None
    out._handler = None
    return out


def _check_files(path: Path, manifest: Mapping[str, Any]) -> None:
    """Every key's file exists with exactly the bytes the manifest's step count implies."""
    n, s = int(manifest["n_steps"]), int(manifest["image_size"])
    dim = int(manifest.get("state_dim", 0))
    for k in step_keys(manifest["cameras"], dim):
        name = _key_name(k)
        per_step = s * s * 3 if name.startswith("pixels/") else (VEC_DIM * 4 if name in VEC_KEYS else 8)
        if name == STATE_KEY:
            per_step = dim * 4
        f = _key_file(path / TD_DIR, k)
        size = f.stat().st_size if f.is_file() else -1
        if size != n * per_step:
            raise DatasetError(f"{path}: {name} has {size} bytes, {n} steps need {n * per_step}; "
                               "delete it and recollect")


@dataclass
class DemoDataset:
    """A complete dataset opened read-only; ``td`` stays on disk, pages load on access."""

    path: Path
    manifest: dict[str, Any]
    td: TensorDict
    episodes: pd.DataFrame
    stats: dict[str, dict[str, list[float]]]
    verified: bool = False  # set when this process wrote it (hashed while writing) or ran verify()

    @classmethod
    def open(cls, path: str | Path, expect: Mapping[str, Any] | None = None) -> DemoDataset:
        """Open a dataset; raise if incomplete, of another format version, or differing from ``expect``.

        ``expect`` maps manifest fields to required values, e.g. ``{"mixture": [...], "seed": 0}``.
        """
        path = Path(path)
        manifest = read_manifest(path)
        diffs = manifest_diffs(manifest, expect or {})
        if diffs:
            raise DatasetMismatchError(path, diffs)
        try:
            _check_files(path, manifest)  # before mapping: a shared mapping would pad a short file
            loaded = TensorDict.load_memmap(path / TD_DIR)
            episodes = pd.read_csv(path / EPISODES, keep_default_na=False)
            stats = json.loads((path / STATS).read_text())
        except DatasetError:
            raise
        except (OSError, ValueError, KeyError, RuntimeError) as e:
            raise DatasetError(f"{path} is damaged ({type(e).__name__}: {e}); delete it and recollect") from e
        n = manifest["n_steps"]
        if tuple(loaded.batch_size) != (n,):
            raise DatasetError(f"{path}: td has batch size {tuple(loaded.batch_size)}, manifest says {n}")
        want_keys = {_key_name(k) for k in step_keys(manifest["cameras"], manifest.get("state_dim", 0))}
        have_keys = {_key_name(k) for k in loaded.keys(include_nested=True, leaves_only=True)}
        if want_keys != have_keys:
            raise DatasetError(f"{path}: td keys {sorted(have_keys)} differ from {sorted(want_keys)}")
        td = TensorDict(
            {k: _private_map(v) for k, v in loaded.items(include_nested=True, leaves_only=True)},
            batch_size=[n],
        ).lock_()
        if len(episodes) != manifest["n_episodes"]:
            raise DatasetError(f"{path}: {len(episodes)} rows in {EPISODES}, manifest says "
                               f"{manifest['n_episodes']}")
        return cls(path=path, manifest=manifest, td=td, episodes=episodes, stats=stats)

    def __reduce__(self):
        # Pickle by path (DataLoader workers, spawn): reopening maps the files again, nothing is copied.
        return (DemoDataset.open, (self.path,))

    # -- convenience --------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.manifest["n_steps"])

    @property
    def n_episodes(self) -> int:
        return int(self.manifest["n_episodes"])

    @property
    def cameras(self) -> list[str]:
        return list(self.manifest["cameras"])

    @property
    def state_dim(self) -> int:
        """Width of the stored privileged state (0: the dataset has none)."""
        return int(self.manifest.get("state_dim", 0))

    @property
    def tasks(self) -> list[str]:
        """Task names; ``td["task_id"]`` indexes this list."""
        return list(self.manifest["tasks"])

    @property
    def instructions(self) -> list[str]:
        """The instruction of each episode, in episode order."""
        return self.episodes["instruction"].astype(str).tolist()

    def episode_slices(self) -> list[slice]:
        """Step range of each episode in ``td``, in episode order."""
        starts, lengths = self.episodes["start"], self.episodes["length"]
        return [slice(int(s), int(s) + int(n)) for s, n in zip(starts, lengths)]

    def episode(self, i: int) -> TensorDict:
        """Steps of episode ``i`` (a view on the memmap, nothing copied)."""
        return self.td[self.episode_slices()[i]]

    def files(self) -> dict[str, Path]:
        """The files the manifest's digests cover, by name: each td key, the episode table, the stats."""
        keys = step_keys(self.cameras, self.state_dim)
        out = {_key_name(k): _key_file(self.path / TD_DIR, k) for k in keys}
        out[EPISODES] = self.path / EPISODES
        if "stats_digest" in self.manifest:  # datasets written before it have none
            out[STATS] = self.path / STATS
        return out

    def verify(self, fix: str | None = None) -> None:
        """Recompute every file's digest (a full read, ~2-2.7 s per GB); raise DamagedDatasetError naming
        the first damaged file and ``fix`` (default: delete the dataset and collect it again)."""
        fix = fix or f"delete {self.path} and collect it again (rerun the command that made it)"
        m, files = self.manifest, self.files()
        episodes_csv = files.pop(EPISODES).read_bytes()
        if _combine_digests(m["key_digests"], episodes_csv) != m["content_hash"]:
            raise DamagedDatasetError(f"dataset {self.path} is damaged: {self.path / EPISODES} (or the "
                                      f"digests of {MANIFEST}) differ from what was written; {fix}")
        digests = {**m["key_digests"], STATS: m.get("stats_digest")}
        check_digests(files, digests, algo="blake2b", what=f"dataset {self.path}", fix=fix,
                      error=DamagedDatasetError)
        self.verified = True


# ----------------------------------------------------------------------------------------------
# Synthetic episodes: exercise the format (and downstream samplers) without the simulator


def synthetic_episode(
    rng: np.random.Generator,
    *,
    length: int,
    cameras: Iterable[str],
    image_size: int,
    task: str = "synthetic",
    suite: str = "synthetic",
    instruction: str = "move somewhere",
) -> dict[str, Any]:
    """A kinematically consistent random episode: each step's target becomes the next step's pose.

    So ``proprio[t + 1][:9] == target[t][:9]`` (up to float32), which lets sampler tests check chunk
    labels exactly. Images are random noise.
    """
    ee = np.zeros((length + 1, VEC_DIM))
    pos = rng.uniform(-0.2, 0.2, 3)
    rot = geometry.rot6d_to_matrix(rng.normal(size=6))
    ee[0] = np.concatenate([pos, geometry.matrix_to_rot6d(rot), [1.0]])
    for t in range(length):
        d_rot = geometry.rot6d_to_matrix(np.array([1, 0, 0, 0, 1, 0]) + rng.normal(scale=0.05, size=6))
        delta = np.concatenate([rng.normal(scale=0.01, size=3), geometry.matrix_to_rot6d(d_rot),
                                [float(rng.random() < 0.5)]])
        ee[t + 1] = geometry.absolute_target(ee[t], delta)
    proprio = ee[:-1].astype(np.float32)  # (T, 10)
    target = ee[1:].astype(np.float32)  # (T, 10)
    action = geometry.delta_action(ee[:-1], ee[1:]).astype(np.float32)  # (T, 10)
    pixels = {c: rng.integers(0, 256, (length, image_size, image_size, 3), dtype=np.uint8) for c in cameras}
    return {
        "pixels": pixels, "proprio": proprio, "action": action, "target": target, "task": task,
        "suite": suite, "instruction": instruction, "score": 1.0, "success": True,
    }

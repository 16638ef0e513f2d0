"""The demo dataset's format: file names, per-step keys, errors, manifest reading and content digests
(the layout itself is described in ``data/dataset.py``). Shared by the writer and the reader."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from otter_exp.runtime.integrity import IntegrityError, hasher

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


def blake2b(data: bytes) -> str:
    h = hasher("blake2b")
    h.update(data)
    return h.hexdigest()


def combine_digests(digests: Mapping[str, str], episodes_csv: bytes) -> str:
    """The dataset's content hash: every key's digest and the episode table's."""
    h = hasher("blake2b")
    for name in sorted(digests):
        h.update(f"{name}={digests[name]};".encode())
    h.update(blake2b(episodes_csv).encode())
    return h.hexdigest()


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


def leaf_shapes(manifest: Mapping[str, Any]) -> dict[str, tuple[tuple[int, ...], Any]]:
    """Each per-step key's (shape, torch dtype) that the manifest's step count, image size, cameras and
    state width imply, by key name (``pixels/<cam>``)."""
    import torch

    n, s, dim = int(manifest["n_steps"]), int(manifest["image_size"]), int(manifest.get("state_dim", 0))
    out = {f"pixels/{c}": ((n, s, s, 3), torch.uint8) for c in sorted(manifest["cameras"])}
    out.update({k: ((n, VEC_DIM), torch.float32) for k in VEC_KEYS})
    if dim:
        out[STATE_KEY] = ((n, dim), torch.float32)
    out.update({k: ((n,), torch.int64) for k in INDEX_KEYS})
    return out

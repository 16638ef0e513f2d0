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

``td`` is the project's one store of per-frame arrays (``data/store.py``, shared with the feature
cache): a TensorDict memmap read through tensordict's public API and mapped copy-on-write. The
format is split by job: ``format`` (names, keys, errors, manifest), ``writer`` (``DatasetWriter``),
``reader`` (``DemoDataset``), ``synthetic`` (random episodes for tests); this module is their face.
"""

from otter_exp.data.format import (
    FORMAT_VERSION,
    MANIFEST,
    STAGING_PREFIX,
    STATE_KEY,
    DamagedDatasetError,
    DatasetError,
    DatasetMismatchError,
    IncompleteDatasetError,
)
from otter_exp.data.reader import DemoDataset
from otter_exp.data.synthetic import synthetic_episode
from otter_exp.data.writer import DatasetWriter

__all__ = [
    "FORMAT_VERSION", "MANIFEST", "STAGING_PREFIX", "STATE_KEY", "DamagedDatasetError", "DatasetError",
    "DatasetMismatchError", "DatasetWriter", "DemoDataset", "IncompleteDatasetError", "synthetic_episode",
]

"""Reading a demo dataset: ``DemoDataset.open`` checks the manifest, maps the store copy-on-write
(``data/store.py``) and checks it against the manifest; ``verify`` recomputes the content digests."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from tensordict import TensorDict

from otter_exp.data.format import (
    EPISODES,
    MANIFEST,
    STATS,
    TD_DIR,
    DamagedDatasetError,
    DatasetError,
    DatasetMismatchError,
    combine_digests,
    leaf_shapes,
    manifest_diffs,
    read_manifest,
    step_keys,
)
from otter_exp.data.store import StoreError, key_name, leaf_file, open_store
from otter_exp.runtime.integrity import check_digests


def _describe(shapes: Mapping[str, tuple]) -> str:
    return ", ".join(f"{k} {tuple(s)} {str(d).removeprefix('torch.')}"
                     for k, (s, d) in sorted(shapes.items()))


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
            td = open_store(path / TD_DIR)
            episodes = pd.read_csv(path / EPISODES, keep_default_na=False)
            stats = json.loads((path / STATS).read_text())
        except (StoreError, OSError, ValueError, KeyError, RuntimeError) as e:
            raise DatasetError(f"{path} is damaged ({type(e).__name__}: {e}); delete it and recollect") from e
        if tuple(td.batch_size) != (manifest["n_steps"],):
            raise DatasetError(f"{path}: td has batch size {tuple(td.batch_size)}, manifest says "
                               f"{manifest['n_steps']}; delete it and recollect")
        want = leaf_shapes(manifest)
        have = {key_name(k): (tuple(v.shape), v.dtype) for k, v in td.items(True, True)}
        if have != want:
            raise DatasetError(f"{path}: td holds {_describe(have)}, the manifest implies {_describe(want)}; "
                               "delete it and recollect")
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
        out = {key_name(k): leaf_file(self.path / TD_DIR, k) for k in keys}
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
        if combine_digests(m["key_digests"], episodes_csv) != m["content_hash"]:
            raise DamagedDatasetError(f"dataset {self.path} is damaged: {self.path / EPISODES} (or the "
                                      f"digests of {MANIFEST}) differ from what was written; {fix}")
        digests = {**m["key_digests"], STATS: m.get("stats_digest")}
        check_digests(files, digests, algo="blake2b", what=f"dataset {self.path}", fix=fix,
                      error=DamagedDatasetError)
        self.verified = True

"""Batches of (images, captions, positive matrix) drawn from a rendered corpus.

Why batches of twin pairs: both renders of a pair land in the same batch, so a caption naming the
object that differs between them has a hard negative right next to its positive. Captions are
sampled afresh each time an image is drawn, so every epoch sees new phrasings.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from otter_exp.pretrain.captions import positive_matrix, sample_caption
from otter_exp.pretrain.corpus import load_records


class Corpus:
    """A rendered corpus folder: images memmap (N, H, W, 3) uint8, seg memmap, scene records."""

    def __init__(self, path: str | Path):
        path = Path(path)
        for name in ("images.npy", "seg.npy", "scenes.jsonl"):
            if not (path / name).exists():
                raise FileNotFoundError(
                    f"{path / name} missing; render the corpus with `python -m otter_exp.pretrain.corpus "
                    f"--out {path} ...`"
                )
        self.path = path
        self.images = np.load(path / "images.npy", mmap_mode="r")
        self.seg = np.load(path / "seg.npy", mmap_mode="r")
        self.records = load_records(path)
        if len(self.records) != len(self.images):
            raise ValueError(f"{path}: {len(self.records)} records for {len(self.images)} images")

    def __len__(self) -> int:
        return len(self.images)

    @property
    def image_size(self) -> int:
        return int(self.images.shape[1])


class BatchSampler:
    """Endless batches; groups (a scene and its twin) are drawn without replacement per epoch."""

    def __init__(self, corpus: Corpus, batch_size: int, seed: int = 0, p_single: float = 0.55):
        if batch_size < 2 or batch_size % 2:
            raise ValueError(f"batch_size={batch_size} must be even and >= 2")
        self.corpus, self.batch_size, self.p_single = corpus, batch_size, p_single
        self.rng = np.random.default_rng(seed)
        groups: dict[int, list[int]] = {}
        for r in corpus.records:
            groups.setdefault(r.get("group", r["i"]), []).append(r["i"])
        self.groups = list(groups.values())
        self._order: list[int] = []
        self.epoch = 0

    def _next_groups(self) -> list[list[int]]:
        out, n = [], 0
        while n < self.batch_size:
            if not self._order:
                self._order = list(self.rng.permutation(len(self.groups)))
                self.epoch += 1
            g = self.groups[self._order.pop()]
            out.append(g[: self.batch_size - n])
            n += len(out[-1])
        return out

    def sample(self) -> dict:
        """{"images": uint8 (B, H, W, 3), "captions": list[str], "positive": bool (B, B), "index"}."""
        idx = np.array([i for g in self._next_groups() for i in g])
        recs = [self.corpus.records[i] for i in idx]
        caps = [sample_caption(r, self.rng, r.get("changed", -1), self.p_single) for r in recs]
        pos = positive_matrix(recs, [q for _, q in caps], own=list(range(len(idx))))
        order = np.argsort(idx)  # memmap reads in increasing order
        images = np.empty((len(idx), *self.corpus.images.shape[1:]), dtype=np.uint8)
        images[order] = self.corpus.images[idx[order]]
        return {
            "images": torch.from_numpy(images),
            "captions": [t for t, _ in caps],
            "positive": torch.from_numpy(pos),
            "index": idx,
        }

"""Batch sampling from the one store (data/store.py) against the layouts it replaced, side by side.

    python -m benchmarks.bench_store [--encoder emb_small] [--episodes 6] [--length 60] [--batch 64]
                                     [--views 2] [--steps 20] [--rounds 5] [--threads 1]

Rows, old against new, on the same bytes:

- ``cache gather``: one training batch's cached features (B x T frames, one view each, every camera).
  Old: store format 1, ``.npy`` files opened with ``np.load(mmap_mode="r")`` and gathered by numpy
  fancy indexing (the code data/cache.py had). New: ``FeatureCache.gather`` on the store's
  copy-on-write leaves (torch indexing).
- ``pixels gather``: the frames of one batch from the dataset (the trainable-encoder path). Old: the
  dataset's leaves as tensordict's ``MemoryMappedTensor`` (the class the private remap produced; here
  through ``load_memmap``, same pages). New: plain tensors mapped copy-on-write.
- ``batch (cache)`` / ``batch (pixels)``: the whole ``BatchSource.next`` with each (windows, labels,
  text, and the gather above).

Variants are interleaved in rounds (the machine's cores are shared) and each row reports the best
round's mean ms per call. Everything sits in the page cache: this measures the indexing, not a disk.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from benchmarks.bench_train import make_dataset
from benchmarks.common import load, machine, random_encoder_setup, table
from otter_exp.data.augment import AugmentParams
from otter_exp.data.batches import BatchSource
from otter_exp.data.cache import build_cache


class NpyCache:
    """The feature cache as store format 1 read it: one ``.npy`` memmap per camera and part."""

    def __init__(self, cache, root: Path):
        self.views = cache.views
        self.patches, self.cls = {}, {}
        for cam in cache.patches:
            for part, src in (("patches", cache.patches), ("cls", cache.cls)):
                f = root / f"{part}_{cam}.npy"
                np.save(f, src[cam].numpy())
                getattr(self, part)[cam] = np.load(f, mmap_mode="r")

    def gather(self, frames: torch.Tensor, views: torch.Tensor) -> dict[tuple[str, str], torch.Tensor]:
        f = frames.reshape(-1).numpy()
        v = views.reshape(-1).numpy()
        out = {}
        for cam in self.patches:
            p = torch.from_numpy(self.patches[cam][f, v])  # (B*T, P, D)
            c = torch.from_numpy(self.cls[cam][f, v])  # (B*T, D)
            out["patches", cam] = p.reshape(*frames.shape, *p.shape[1:])
            out["cls", cam] = c.reshape(*frames.shape, c.shape[-1])
        return out


def best_of_rounds(variants: dict[str, callable], steps: int, rounds: int) -> dict[str, float]:
    """Best (lowest) mean ms per call of each variant over ``rounds`` interleaved rounds."""
    best = {name: float("inf") for name in variants}
    for fn in variants.values():
        fn()  # warm-up: pages in, allocator primed
    for _ in range(rounds):
        for name, fn in variants.items():
            t0 = time.perf_counter()
            for _ in range(steps):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t0) * 1e3 / steps)
    return best


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--encoder", default="emb_small")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--length", type=int, default=60)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--views", type=int, default=2, help="augmented views per frame in the cache")
    ap.add_argument("--steps", type=int, default=20, help="calls per round and variant")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    args = ap.parse_args(argv)
    cfg, cams, enc = random_encoder_setup(args.encoder, args.threads)
    print(f"machine: {machine()}; {load()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ds = make_dataset(tmp, cams, int(cfg.encoder.image_size), args.episodes, args.length)
        cache = build_cache(enc, ds, root=tmp, encoder_name=cfg.encoder.name, readout=enc.readout,
                            views=args.views, augment=AugmentParams.from_train_cfg(cfg.train),
                            progress=False, log=lambda *_: None)
        old_cache = NpyCache(cache, tmp)
        old_ds = dataclasses.replace(ds, td=TensorDict.load_memmap(ds.path / "td"))
        with torch.no_grad():
            text = enc.encode_text(sorted(set(ds.instructions)))
        common = dict(context=int(cfg.policy.context), horizon=int(cfg.policy.horizon), batch_size=args.batch,
                      cameras=cams, text=text, text_instructions=sorted(set(ds.instructions)))
        sources = {
            ("batch (cache)", "old"): BatchSource(ds, cache=old_cache, **common),
            ("batch (cache)", "new"): BatchSource(ds, cache=cache, **common),
            ("batch (pixels)", "old"): BatchSource(old_ds, **common),
            ("batch (pixels)", "new"): BatchSource(ds, **common),
        }
        w = sources["batch (cache)", "new"].sampler.sample(args.batch, torch.Generator().manual_seed(0))
        views = torch.randint(0, cache.views, w.frames.shape, generator=torch.Generator().manual_seed(1))
        flat = w.frames.reshape(-1)
        for name, c in (("old", old_cache), ("new", cache)):  # the same bytes either way
            a, b = c.gather(w.frames, views), cache.gather(w.frames, views)
            assert all(torch.equal(a[k], b[k]) for k in b), name
        variants = {
            ("cache gather", "old"): lambda: old_cache.gather(w.frames, views),
            ("cache gather", "new"): lambda: cache.gather(w.frames, views),
            ("pixels gather", "old"): lambda: [old_ds.td["pixels", c][flat] for c in cams],
            ("pixels gather", "new"): lambda: [ds.td["pixels", c][flat] for c in cams],
        }
        for key, src in sources.items():
            gen = torch.Generator().manual_seed(0)
            variants[key] = lambda src=src, gen=gen: src.next(gen)
        best = best_of_rounds(variants, args.steps, args.rounds)
    rows = []
    for what in dict.fromkeys(k[0] for k in best):
        old, new = best[what, "old"], best[what, "new"]
        rows.append({"what": what, "old ms": f"{old:.3f}", "new ms": f"{new:.3f}",
                     "new/old": f"{new / old:.2f}"})
    print(f"batch {args.batch} windows x T={cfg.policy.context}, {len(cams)} cameras, {len(ds)} frames, "
          f"{cache.views} views; best of {args.rounds} rounds x {args.steps} calls")
    print(table(rows, ["what", "old ms", "new ms", "new/old"]))
    print(f"{load()}")
    return {"rows": rows}


if __name__ == "__main__":
    main()

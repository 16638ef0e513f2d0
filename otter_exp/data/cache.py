"""Frozen-encoder feature cache: per-frame encoder outputs computed once, stored on disk as fp16.

With a frozen encoder, running it at every training step is the dominant cost (B x T x cameras images)
and gives the same features every time. The cache encodes every frame of a dataset ``views`` times,
each time under a fresh draw of the paper's augmentation, so that caching and augmentation coexist: the
trainer picks one of the K views per frame. Instruction features are cached once per instruction.

Layout of ``<root>/features/<encoder>-<key>/``::

    td/        the store (data/store.py, the dataset's format: a TensorDict memmap), batch size []:
               ("patches", cam) fp16 (N, K, P, D)  per-patch features f_v of each view
               ("cls", cam)     fp16 (N, K, D)     the pooled/CLS feature of each view
               encoded          bool (N, K)        set once a chunk's features of every camera are on
                                                   disk: the build resumes after the last set chunk
               ("text", "features") fp32 (U, L, D), ("text", "mask") bool (U, L): one row per distinct
                                                   instruction (``meta.json`` lists them)
    meta.json  the key fields, the store format, size, each file's bytes and sha256, and
               ``complete: true``, written last

The key hashes everything that changes the stored numbers: the encoder's ``weights_id`` and readout,
the dataset's content hash, the cameras, the augmentation parameters and the number of views. A
directory whose ``meta.json`` disagrees with the expected key fields is refused, never used; so is one
of the older layout (``.npy`` arrays, store format 1), naming the command that rebuilds it. Each chunk
of frames draws its augmentation from a generator seeded by (key, chunk), so a resumed build writes
exactly the bytes an uninterrupted one would. ``FeatureCache.verify`` compares the files with the
sha256 digests recorded when the build finished (the pipeline does so when a run adopts the cache).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from otter_exp.data import store
from otter_exp.data.augment import Augment, AugmentParams
from otter_exp.runtime.appfiles import AppFileError, read_json
from otter_exp.runtime.device import autocast
from otter_exp.runtime.diskspace import DiskFullError, disk_full, ensure_free, is_disk_full, preallocate
from otter_exp.runtime.integrity import IntegrityError, check_digests, file_digest, stable_hash
from otter_exp.runtime.locks import product_lock
from otter_exp.runtime.rundir import atomic_write_text

KEY_VERSION = 1  # of the stored numbers (part of the key): unchanged by the store format
FORMAT_VERSION = 2  # of the layout: 1 was .npy arrays + progress.json, 2 the TensorDict store
META = "meta.json"
TD_DIR = "td"
# Frames per chunk. Fixed, because the augmentation seed of a chunk depends on where it starts.
CHUNK_FRAMES = 128
_FIX = "delete {path} and rerun (`python -m otter_exp stage=cache` with the run's overrides): the cache " \
       "is encoded again"


class CacheError(RuntimeError):
    """A feature cache that cannot be used for this config (incomplete, mismatching or corrupt)."""


class DamagedCacheError(CacheError, IntegrityError):
    """A cache file's bytes differ from the digest recorded when the build finished."""


def key_fields(encoder, dataset, *, views: int, augment: AugmentParams | None, readout: str,
               precision: str = "fp32") -> dict:
    """Everything that determines the cached numbers. ``precision``: what the encoder computes in
    (bf16 features differ from float32 ones by ~0.7%); in the key only when not float32, so the keys
    of the caches built before it existed stay the same."""
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"cache precision {precision!r}: use fp32 or bf16")
    if views < 1:
        raise ValueError(f"train.cache_views={views} must be >= 1")
    if augment is None and views > 1:
        raise ValueError(f"train.cache_views={views} without augmentation would store identical views; use 1")
    fields = {
        "format_version": KEY_VERSION,
        "weights_id": str(encoder.weights_id),
        "readout": readout,
        "dataset_hash": dataset.manifest["content_hash"],
        "n_frames": len(dataset),
        "cameras": sorted(dataset.cameras),
        "augment": augment.to_dict() if augment is not None else None,
        "views": int(views),
    }
    if precision != "fp32":
        fields["precision"] = precision
    return fields


def cache_dir(root: str | Path, encoder_name: str, fields: dict[str, Any]) -> Path:
    return Path(root) / "features" / f"{encoder_name}-{stable_hash(fields, 12)}"


@dataclass
class FeatureCache:
    """An opened, complete cache (its store mapped copy-on-write). ``gather`` returns the stored fp16
    features of the chosen views."""

    path: Path
    meta: dict[str, Any]
    td: TensorDict  # the store: ("patches", cam) (N, K, P, D), ("cls", cam) (N, K, D), text, encoded
    instructions: list[str]
    verified: bool = False  # set when this process built it or ran verify()

    def __reduce__(self):
        # Pickle by path (DataLoader workers): reopening maps the files again, nothing is copied.
        return (open_cache, (self.path, self.meta["key"]))

    @property
    def views(self) -> int:
        return int(self.meta["key"]["views"])

    @property
    def nbytes(self) -> int:
        return int(self.meta["bytes"])

    @property
    def patches(self) -> dict[str, torch.Tensor]:
        """cam -> (N, K, P, D) fp16, on disk."""
        return {cam: self.td["patches", cam] for cam in self.meta["key"]["cameras"]}

    @property
    def cls(self) -> dict[str, torch.Tensor]:
        """cam -> (N, K, D) fp16, on disk."""
        return {cam: self.td["cls", cam] for cam in self.meta["key"]["cameras"]}

    @property
    def text(self) -> torch.Tensor:  # (U, L, D) float32
        return self.td["text", "features"]

    @property
    def text_mask(self) -> torch.Tensor:  # (U, L) bool
        return self.td["text", "mask"]

    def gather(self, frames: torch.Tensor, views: torch.Tensor) -> dict[tuple[str, str], torch.Tensor]:
        """frames, views: (B, T) long -> {("patches", cam): (B, T, P, D), ("cls", cam): (B, T, D)}, fp16 as
        stored (the policy upcasts; converting here would copy the largest tensors of the batch twice)."""
        # Row (frame, view) of the (N*K, ...) views: index_select copies whole rows, where advanced
        # indexing with two index tensors is ~10x slower on CPU (benchmarks/bench_store.py).
        rows = frames.reshape(-1) * self.views + views.reshape(-1)  # (B*T,)
        out = {}
        for cam in self.meta["key"]["cameras"]:
            p = self.td["patches", cam].flatten(0, 1).index_select(0, rows)  # (B*T, P, D)
            c = self.td["cls", cam].flatten(0, 1).index_select(0, rows)  # (B*T, D)
            out["patches", cam] = p.reshape(*frames.shape, *p.shape[1:])
            out["cls", cam] = c.reshape(*frames.shape, c.shape[-1])
        return out

    def files(self) -> dict[str, Path]:
        """The files whose digests meta.json records, by their path under the cache directory."""
        return {name: self.path / name for name in self.meta["files"]}

    def verify(self, fix: str | None = None) -> None:
        """Recompute every file's sha256 (a full read, ~2 s per GB); raise DamagedCacheError naming the
        first damaged file and ``fix`` (default: delete the cache, the next run encodes it again)."""
        fix = fix or _FIX.format(path=self.path)
        digests = {name: rec["sha256"] for name, rec in self.meta["files"].items()}
        check_digests(self.files(), digests, algo="sha256", what=f"feature cache {self.path}", fix=fix,
                      error=DamagedCacheError)
        self.verified = True

    def text_index(self, instructions: list[str]) -> torch.Tensor:
        pos = {s: i for i, s in enumerate(self.instructions)}
        missing = [s for s in instructions if s not in pos]
        if missing:
            raise CacheError(f"{self.path}: no cached text features for instructions {missing[:3]}")
        return torch.tensor([pos[s] for s in instructions], dtype=torch.long)


def _refuse_old_layout(path: Path, meta: dict[str, Any] | None) -> None:
    """A directory of store format 1 (``.npy`` arrays, ``progress.json``) is refused, never rewritten."""
    old = (meta is not None and meta.get("format_version") != FORMAT_VERSION) or any(path.glob("*.npy")) \
        or (path / "progress.json").is_file()
    if old:
        found = meta.get("format_version", 1) if meta is not None else 1
        raise CacheError(f"feature cache {path} has the layout of store format {found} (.npy arrays), "
                         f"this version reads format {FORMAT_VERSION} (a TensorDict store); "
                         + _FIX.format(path=path))


def open_cache(path: str | Path, expect: dict[str, Any]) -> FeatureCache:
    """Open a complete cache whose key fields equal ``expect``; raise CacheError otherwise."""
    path = Path(path)
    meta_file = path / META
    if not meta_file.is_file():
        raise CacheError(f"{path} holds no {META}: the cache is missing or its build did not finish")
    fix = _FIX.format(path=path)
    try:
        meta = read_json(meta_file, fix)
    except AppFileError as e:
        raise CacheError(str(e)) from None
    if meta.get("complete") is not True:
        raise CacheError(f"{path} is not marked complete")
    found = meta.get("key", {})
    diffs = sorted(k for k in set(found) | set(expect) if found.get(k) != expect.get(k))
    if diffs:
        detail = "; ".join(f"{k}: cache has {found.get(k)!r}, config needs {expect.get(k)!r}" for k in diffs)
        raise CacheError(f"feature cache {path} does not match the config ({detail})")
    _refuse_old_layout(path, meta)
    sizes = {name: rec["bytes"] for name, rec in meta["files"].items()}
    wrong = [n for n, b in sizes.items() if not (path / n).is_file() or (path / n).stat().st_size != b]
    if wrong:
        raise DamagedCacheError(f"feature cache {path} is damaged: {', '.join(wrong)} not of the size "
                                f"recorded when built; {fix}")
    try:
        td = store.open_store(path / TD_DIR)
    except store.StoreError as e:
        raise DamagedCacheError(f"feature cache {path} is damaged ({e}); {fix}") from e
    _check_shapes(td, path, expect, fix)
    return FeatureCache(path, meta, td, list(meta["instructions"]))


def _check_shapes(td: TensorDict, path: Path, key: dict[str, Any], fix: str) -> None:
    n, k = key["n_frames"], key["views"]
    for cam in key["cameras"]:
        for part in ("patches", "cls"):
            leaf = td.get((part, cam), None)
            if leaf is None or tuple(leaf.shape[:2]) != (n, k):
                shape = None if leaf is None else tuple(leaf.shape)
                raise CacheError(f"{path}: {part} of camera {cam} has shape {shape}, expected "
                                 f"({n}, {k}, ...); {fix}")


@torch.inference_mode()
def build_cache(
    encoder,
    dataset,
    *,
    root: str | Path,
    encoder_name: str,
    readout: str,
    views: int,
    augment: AugmentParams | None,
    device: torch.device | str = "cpu",
    progress: bool = True,
    log=print,
    precision: str = "fp32",
) -> FeatureCache:
    """Return the cache for (encoder, dataset, augmentation, views), encoding only what is missing.
    ``precision="bf16"`` encodes under bf16 autocast (~1.7-2x the images per second on a CPU with
    AVX512-BF16, features within ~0.7% of float32's; ``train.cache_precision``).

    A complete cache is opened without a lock (a read-only ``data_root`` works); a build holds the
    cache's lock, so a second process building the same cache waits, then reuses it."""
    fields = key_fields(encoder, dataset, views=views, augment=augment, readout=readout, precision=precision)
    path = cache_dir(root, encoder_name, fields)
    if not (path / META).is_file():
        with product_lock(path, log=log):
            if not (path / META).is_file():  # not built by the process we waited for
                try:
                    return _build(encoder, dataset, path, fields, views=views, augment=augment,
                                  device=device, progress=progress, log=log)
                except OSError as e:
                    if not is_disk_full(e):
                        raise
                    shutil.rmtree(path, ignore_errors=True)  # its preallocated files fill the disk
                    if isinstance(e, DiskFullError):
                        raise
                    raise disk_full(path.parent, "the feature cache", _FULL_FIX) from e
    cache = open_cache(path, fields)
    log(f"feature cache: reusing {path} ({cache.nbytes / 2**20:.1f} MiB)")
    return cache


_FULL_FIX = "free space there or point data_root at a larger disk; the partial cache was removed"


def encoded_frames(td: TensorDict) -> int:
    """Frames of a (partial) store encoded in full: those before the first frame with a view unset."""
    done = td["encoded"].all(dim=1)  # (N,)
    return int(done.long().cumprod(0).sum())


def _spec(n: int, views: int, cams: list[str], p: torch.Tensor, c: torch.Tensor, f_l: torch.Tensor,
          mask: torch.Tensor) -> TensorDict:
    """The store's layout as meta tensors, from one chunk's outputs p (b, P, D), c (b, D) and the text
    features (U, L, D), mask (U, L)."""
    meta = lambda shape, dtype: torch.empty(shape, dtype=dtype, device="meta")
    leaves = {"encoded": meta((n, views), torch.bool),
              ("text", "features"): meta(tuple(f_l.shape), torch.float32),
              ("text", "mask"): meta(tuple(mask.shape), torch.bool)}
    for cam in cams:
        leaves["patches", cam] = meta((n, views, *p.shape[1:]), torch.float16)
        leaves["cls", cam] = meta((n, views, c.shape[-1]), torch.float16)
    return TensorDict(leaves, batch_size=[], device="meta")


def _allocate(path: Path, spec: TensorDict, n_arrays: int) -> TensorDict:
    """Create the store, every file allocated on disk first (a full disk: an error now, not SIGBUS)."""
    need = sum(store.nbytes(leaf) for leaf in spec.values(include_nested=True, leaves_only=True))
    ensure_free(path, need, f"the feature cache ({n_arrays} arrays)", _FULL_FIX)
    td = store.allocate_store(path / TD_DIR, spec)
    for f in store.leaf_files(path / TD_DIR, spec).values():
        preallocate(f, "the feature cache", _FULL_FIX)
    return td


def _build(encoder, dataset, path: Path, fields: dict[str, Any], *, views: int,
           augment: AugmentParams | None, device, progress: bool, log) -> FeatureCache:
    """Encode what ``path`` (holding this cache's lock) still lacks, then mark it complete."""
    path.mkdir(parents=True, exist_ok=True)
    _refuse_old_layout(path, None)
    n, cams = len(dataset), sorted(dataset.cameras)
    aug = Augment(augment) if augment is not None else None
    seed = int(stable_hash(fields, 12), 16) % (2**62)
    instructions = sorted(set(dataset.episodes["instruction"].astype(str)))
    f_l, mask = encoder.encode_text(instructions)  # (U, L, D), (U, L)

    td, done = None, 0
    if (path / TD_DIR / store.META).is_file():  # an interrupted build: resume after its last whole chunk
        try:
            td = store.open_writable(path / TD_DIR)
        except store.StoreError as e:
            raise CacheError(f"{path} holds a damaged partial build ({e}); delete it and rerun") from e
        _check_shapes(td, path, fields, f"delete {path} and rerun")
        for f in store.leaf_files(path / TD_DIR).values():
            preallocate(f, "the feature cache", _FULL_FIX)
        done = encoded_frames(td)
        done = n if done >= n else done - done % CHUNK_FRAMES

    was_training = getattr(encoder, "training", False)
    if hasattr(encoder, "eval"):
        encoder.eval()
    bar = tqdm(total=n, initial=done, desc="cache", unit="frame", disable=None if progress else True,
               mininterval=5)  # None: a bar only on a terminal
    try:
        for start in range(done, n, CHUNK_FRAMES):
            stop = min(start + CHUNK_FRAMES, n)
            gen = torch.Generator().manual_seed(seed + start)
            for cam in cams:
                pix = dataset.td["pixels", cam][start:stop].clone()  # (b, H, W, 3) uint8
                for k in range(views):
                    imgs = aug(pix, gen) if aug is not None else pix
                    with autocast(torch.device(device), fields.get("precision", "fp32")):
                        feats = encoder.encode_image(encoder.preprocess(imgs.to(device)))
                    p = feats["patches"].float().cpu().half()  # (b, P, D)
                    c = feats["cls"].float().cpu().half()  # (b, D)
                    if td is None:
                        td = _allocate(path, _spec(n, views, cams, p, c, f_l, mask), 2 * len(cams))
                    td["patches", cam][start:stop, k] = p
                    td["cls", cam][start:stop, k] = c
            store.sync(path / TD_DIR)  # the chunk's features are on disk before it is marked encoded
            td["encoded"][start:stop] = True
            store.sync(path / TD_DIR)
            bar.update(stop - start)
    finally:
        bar.close()
        if was_training:
            encoder.train()

    td["text", "features"].copy_(f_l.float().cpu())
    td["text", "mask"].copy_(mask.bool().cpu())
    store.sync(path / TD_DIR)
    files = {str(f.relative_to(path)): f for f in store.leaf_files(path / TD_DIR).values()}
    nbytes = sum(f.stat().st_size for f in files.values())
    meta = {"key": fields, "format_version": FORMAT_VERSION, "instructions": instructions, "bytes": nbytes,
            "shapes": {store.key_name(k): list(v.shape) for k, v in td.items(True, True)},
            "files": {name: {"bytes": f.stat().st_size, "sha256": file_digest(f)}
                      for name, f in files.items()},
            "complete": True}
    atomic_write_text(path / META, json.dumps(meta, indent=1))
    log(f"feature cache: built {path} ({nbytes / 2**20:.1f} MiB: {n} frames x {views} views x "
        f"{len(cams)} cameras)")
    cache = open_cache(path, fields)
    cache.verified = True  # hashed just now, after the build
    return cache

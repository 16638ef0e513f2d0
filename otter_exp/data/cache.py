"""Frozen-encoder feature cache: per-frame encoder outputs computed once, stored on disk as fp16 memmaps.

With a frozen encoder, running it at every training step is the dominant cost (B x T x cameras images)
and gives the same features every time. The cache encodes every frame of a dataset ``views`` times,
each time under a fresh draw of the paper's augmentation, so that caching and augmentation coexist: the
trainer picks one of the K views per frame. Instruction features are cached once per instruction.

Layout of ``<root>/features/<encoder>-<key>/``::

    patches_<cam>.npy  fp16 (N, K, P, D)   per-patch features f_v of each view
    cls_<cam>.npy      fp16 (N, K, D)      the pooled/CLS feature of each view
    text.safetensors   features fp32 (U, L, D), mask bool (U, L): one row per distinct instruction
    progress.json      frames encoded so far (the build resumes from it after a crash)
    meta.json          the key fields, shapes, size, each file's bytes and sha256, and ``complete: true``,
                       written last

The key hashes everything that changes the stored numbers: the encoder's ``weights_id`` and readout,
the dataset's content hash, the cameras, the augmentation parameters and the number of views. A
directory whose ``meta.json`` disagrees with the expected key fields is refused, never used. Each
chunk of frames draws its augmentation from a generator seeded by (key, chunk), so a resumed build
writes exactly the bytes an uninterrupted one would. ``FeatureCache.verify`` compares the files with
the sha256 digests recorded when the build finished (the pipeline does so when a run adopts the cache).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from tqdm.auto import tqdm

from otter_exp.data.augment import Augment, AugmentParams
from otter_exp.runtime.appfiles import AppFileError, read_json
from otter_exp.runtime.diskspace import DiskFullError, disk_full, ensure_free, is_disk_full, preallocate
from otter_exp.runtime.integrity import IntegrityError, check_digests, file_digest, stable_hash
from otter_exp.runtime.locks import product_lock
from otter_exp.runtime.rundir import atomic_write_text

FORMAT_VERSION = 1
META = "meta.json"
PROGRESS = "progress.json"
TEXT = "text.safetensors"
# Frames per chunk. Fixed, because the augmentation seed of a chunk depends on where it starts.
CHUNK_FRAMES = 128


class CacheError(RuntimeError):
    """A feature cache that cannot be used for this config (incomplete, mismatching or corrupt)."""


class DamagedCacheError(CacheError, IntegrityError):
    """A cache file's bytes differ from the digest recorded when the build finished."""


def key_fields(encoder, dataset, *, views: int, augment: AugmentParams | None, readout: str) -> dict:
    """Everything that determines the cached numbers."""
    if views < 1:
        raise ValueError(f"train.cache_views={views} must be >= 1")
    if augment is None and views > 1:
        raise ValueError(f"train.cache_views={views} without augmentation would store identical views; use 1")
    return {
        "format_version": FORMAT_VERSION,
        "weights_id": str(encoder.weights_id),
        "readout": readout,
        "dataset_hash": dataset.manifest["content_hash"],
        "n_frames": len(dataset),
        "cameras": sorted(dataset.cameras),
        "augment": augment.to_dict() if augment is not None else None,
        "views": int(views),
    }


def cache_dir(root: str | Path, encoder_name: str, fields: dict[str, Any]) -> Path:
    return Path(root) / "features" / f"{encoder_name}-{stable_hash(fields, 12)}"


@dataclass
class FeatureCache:
    """An opened, complete cache. ``gather`` returns the stored fp16 features of the chosen views."""

    path: Path
    meta: dict[str, Any]
    patches: dict[str, np.ndarray]  # cam -> memmap (N, K, P, D) fp16
    cls: dict[str, np.ndarray]  # cam -> memmap (N, K, D) fp16
    text: torch.Tensor  # (U, L, D) float32
    text_mask: torch.Tensor  # (U, L) bool
    instructions: list[str]
    verified: bool = False  # set when this process built it or ran verify()

    @property
    def views(self) -> int:
        return int(self.meta["key"]["views"])

    @property
    def nbytes(self) -> int:
        return int(self.meta["bytes"])

    def gather(self, frames: torch.Tensor, views: torch.Tensor) -> dict[tuple[str, str], torch.Tensor]:
        """frames, views: (B, T) long -> {("patches", cam): (B, T, P, D), ("cls", cam): (B, T, D)}, fp16 as
        stored (the policy upcasts; converting here would copy the largest tensors of the batch twice)."""
        f = frames.reshape(-1).numpy()
        v = views.reshape(-1).numpy()
        out = {}
        for cam in self.patches:
            p = torch.from_numpy(self.patches[cam][f, v])  # (B*T, P, D)
            c = torch.from_numpy(self.cls[cam][f, v])  # (B*T, D)
            out["patches", cam] = p.reshape(*frames.shape, *p.shape[1:])
            out["cls", cam] = c.reshape(*frames.shape, c.shape[-1])
        return out

    def files(self) -> dict[str, Path]:
        """The files whose digests meta.json records ({} for a cache built before digests were)."""
        return {name: self.path / name for name in self.meta.get("files", {})}

    def verify(self, fix: str | None = None) -> None:
        """Recompute every file's sha256 (a full read, ~2 s per GB); raise DamagedCacheError naming the
        first damaged file and ``fix`` (default: delete the cache, the next run encodes it again)."""
        fix = fix or f"delete {self.path} and rerun: the cache is encoded again"
        digests = {name: rec["sha256"] for name, rec in self.meta.get("files", {}).items()}
        check_digests(self.files(), digests, algo="sha256", what=f"feature cache {self.path}", fix=fix,
                      error=DamagedCacheError)
        self.verified = True

    def text_index(self, instructions: list[str]) -> torch.Tensor:
        pos = {s: i for i, s in enumerate(self.instructions)}
        missing = [s for s in instructions if s not in pos]
        if missing:
            raise CacheError(f"{self.path}: no cached text features for instructions {missing[:3]}")
        return torch.tensor([pos[s] for s in instructions], dtype=torch.long)


def open_cache(path: str | Path, expect: dict[str, Any]) -> FeatureCache:
    """Open a complete cache whose key fields equal ``expect``; raise CacheError otherwise."""
    path = Path(path)
    meta_file = path / META
    if not meta_file.is_file():
        raise CacheError(f"{path} holds no {META}: the cache is missing or its build did not finish")
    fix = f"delete {path} and rerun: the cache is encoded again"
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
    patches, cls = {}, {}
    n, k = expect["n_frames"], expect["views"]
    sizes = {name: rec["bytes"] for name, rec in meta.get("files", {}).items()}
    wrong = [n for n, b in sizes.items() if not (path / n).is_file() or (path / n).stat().st_size != b]
    if wrong:
        raise DamagedCacheError(f"feature cache {path} is damaged: {', '.join(wrong)} not of the size "
                                f"recorded when built; {fix}")
    try:
        for cam in expect["cameras"]:
            patches[cam] = np.load(path / f"patches_{cam}.npy", mmap_mode="r")
            cls[cam] = np.load(path / f"cls_{cam}.npy", mmap_mode="r")
            if patches[cam].shape[:2] != (n, k) or cls[cam].shape[:2] != (n, k):
                raise CacheError(f"{path}: arrays of camera {cam} have shape {patches[cam].shape}, "
                                 f"expected ({n}, {k}, ...); {fix}")
        text = load_file(str(path / TEXT))
    except (OSError, ValueError, SafetensorError) as e:
        raise DamagedCacheError(f"feature cache {path} is damaged ({type(e).__name__}: {e}); {fix}") from e
    return FeatureCache(path, meta, patches, cls, text["features"].float(), text["mask"].bool(),
                        list(meta["instructions"]))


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
) -> FeatureCache:
    """Return the cache for (encoder, dataset, augmentation, views), encoding only what is missing.

    A complete cache is opened without a lock (a read-only ``data_root`` works); a build holds the
    cache's lock, so a second process building the same cache waits, then reuses it."""
    fields = key_fields(encoder, dataset, views=views, augment=augment, readout=readout)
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


def _build(encoder, dataset, path: Path, fields: dict[str, Any], *, views: int,
           augment: AugmentParams | None, device, progress: bool, log) -> FeatureCache:
    """Encode what ``path`` (holding this cache's lock) still lacks, then mark it complete."""
    path.mkdir(parents=True, exist_ok=True)
    n, cams = len(dataset), sorted(dataset.cameras)
    aug = Augment(augment) if augment is not None else None
    seed = int(stable_hash(fields, 12), 16) % (2**62)

    done = 0
    if (path / PROGRESS).is_file():
        prog = read_json(path / PROGRESS, f"delete {path} to encode the cache from the start")
        if prog.get("key") != fields:
            raise CacheError(f"{path} holds a partial build for another key; remove the directory")
        done = int(prog["done"])
    arrays: dict[str, np.ndarray] = {}

    def _open(name: str, shape: tuple[int, ...]) -> np.ndarray:
        f = path / f"{name}.npy"
        if done > 0 and f.is_file():
            a = np.load(f, mmap_mode="r+")
            if a.shape != shape:
                raise CacheError(f"{f} has shape {a.shape}, expected {shape}; remove {path}")
        else:
            a = np.lib.format.open_memmap(f, mode="w+", dtype=np.float16, shape=shape)
        preallocate(f, "the feature cache", _FULL_FIX)  # a full disk: an error now, not SIGBUS later
        return a

    def _check_space(shapes: list[tuple[int, ...]]) -> None:
        need = sum(2 * int(np.prod(sh)) for sh in shapes)  # fp16
        have = sum(f.stat().st_blocks * 512 for f in path.glob("*.npy")) if done > 0 else 0
        ensure_free(path, need - have, f"the feature cache ({len(shapes)} arrays)", _FULL_FIX)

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
                    feats = encoder.encode_image(encoder.preprocess(imgs.to(device)))
                    p = feats["patches"].float().cpu().numpy().astype(np.float16)  # (b, P, D)
                    c = feats["cls"].float().cpu().numpy().astype(np.float16)  # (b, D)
                    if not arrays:
                        _check_space([s for cm in cams for s in ((n, views, *p.shape[1:]),
                                                                  (n, views, c.shape[-1]))])
                        for cm in cams:
                            arrays[f"patches_{cm}"] = _open(f"patches_{cm}", (n, views, *p.shape[1:]))
                            arrays[f"cls_{cm}"] = _open(f"cls_{cm}", (n, views, c.shape[-1]))
                    arrays[f"patches_{cam}"][start:stop, k] = p
                    arrays[f"cls_{cam}"][start:stop, k] = c
            for a in arrays.values():
                a.flush()
            atomic_write_text(path / PROGRESS, json.dumps({"key": fields, "done": stop}))
            bar.update(stop - start)
    finally:
        bar.close()
        if was_training:
            encoder.train()

    instructions = sorted(set(dataset.episodes["instruction"].astype(str)))
    f_l, mask = encoder.encode_text(instructions)  # (U, L, D), (U, L)
    tmp = path / f".{TEXT}.tmp{os.getpid()}"
    save_file({"features": f_l.float().cpu().contiguous(), "mask": mask.bool().cpu().contiguous()}, str(tmp))
    os.replace(tmp, path / TEXT)
    nbytes = sum(f.stat().st_size for f in path.iterdir() if f.is_file())
    names = [f"{k}.npy" for k in sorted(arrays)] + [TEXT]
    files = {n: {"bytes": (path / n).stat().st_size, "sha256": file_digest(path / n)} for n in names}
    meta = {"key": fields, "instructions": instructions, "bytes": nbytes, "complete": True,
            "shapes": {k: list(a.shape) for k, a in arrays.items()}, "files": files}
    atomic_write_text(path / META, json.dumps(meta, indent=1))
    log(f"feature cache: built {path} ({nbytes / 2**20:.1f} MiB: {n} frames x {views} views x "
        f"{len(cams)} cameras)")
    cache = open_cache(path, fields)
    cache.verified = True  # hashed just now, after the build
    return cache

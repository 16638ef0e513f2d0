"""The one on-disk store of per-frame arrays: a TensorDict memmap directory, read and written only
through tensordict's and torch's public API. The demo dataset (``<dataset>/td``) and the feature cache
(``<cache>/td``) both use it.

A store directory is what ``TensorDict.memmap_`` writes: tensordict's ``meta.json`` (keys, shapes,
dtypes, batch size) and one ``<key>.memmap`` file of raw bytes per leaf, nested keys as folders.

Reading (``open_store``) never maps a file shared: the layout comes from ``meta.json`` alone
(``load_memmap(device="meta")`` opens no leaf), every file's size is checked against it first (a
shared mapping of a short file would extend it), then each leaf is mapped copy-on-write with
``torch.from_file(shared=False)``: pages load on access, a write to a leaf stays in this process,
and a read-only ``data_root`` works. Writing goes through ``memmap_like`` (a preallocated store) or
``MemoryMappedTensor.from_filename`` + ``memmap_`` (files a writer streamed itself), and
``load_memmap`` for a writable view of a partial store that a build resumes.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict import MemoryMappedTensor, TensorDict

META = "meta.json"  # tensordict's own
SUFFIX = ".memmap"

Key = tuple[str, ...] | str


class StoreError(RuntimeError):
    """A store directory whose files do not match its own layout (missing, short, unreadable)."""


def key_name(key: Key) -> str:
    """``("pixels", "wrist")`` -> ``"pixels/wrist"``: a leaf's name in manifests and messages."""
    return key if isinstance(key, str) else "/".join(key)


def leaf_file(root: str | Path, key: Key) -> Path:
    """Where tensordict stores the leaf ``key`` under ``root``. Keys are ``[A-Za-z0-9_]`` words, which
    tensordict's key encoding leaves as they are (tests/data/test_store.py checks it against
    ``load_memmap``'s own filenames, so a tensordict release that changes it fails there)."""
    parts = (key,) if isinstance(key, str) else tuple(key)
    return Path(root).joinpath(*parts[:-1], parts[-1] + SUFFIX)


def layout(root: str | Path) -> TensorDict:
    """The store's keys, shapes, dtypes and batch size as a TensorDict of meta tensors: reads
    ``meta.json`` only, maps no file."""
    root = Path(root)
    if not (root / META).is_file():
        raise StoreError(f"{root} holds no {META}: not a TensorDict memmap store")
    try:
        return TensorDict.load_memmap(root, device="meta")
    except (OSError, ValueError, KeyError, RuntimeError) as e:
        raise StoreError(f"{root / META} cannot be read ({type(e).__name__}: {e})") from e


def leaf_files(root: str | Path, spec: TensorDict | None = None) -> dict[str, Path]:
    """Every leaf's file by name (``key_name``), from ``spec`` or the store's own layout."""
    spec = layout(root) if spec is None else spec
    return {key_name(k): leaf_file(root, k) for k in spec.keys(include_nested=True, leaves_only=True)}


def nbytes(leaf: torch.Tensor) -> int:
    return leaf.numel() * leaf.element_size()


def open_store(root: str | Path) -> TensorDict:
    """The store mapped copy-on-write and locked (no key can be added or removed); raises StoreError
    naming the first file whose size differs from what the layout implies."""
    root = Path(root)
    spec = layout(root)
    leaves = {}
    for key, leaf in spec.items(include_nested=True, leaves_only=True):
        f = leaf_file(root, key)
        size = f.stat().st_size if f.is_file() else -1
        if size != nbytes(leaf):
            raise StoreError(f"{f} has {size} bytes, its shape {tuple(leaf.shape)} {leaf.dtype} needs "
                             f"{nbytes(leaf)}")
        flat = torch.from_file(str(f), shared=False, size=leaf.numel(), dtype=leaf.dtype)
        leaves[key] = flat.view(leaf.shape)
    return TensorDict(leaves, batch_size=spec.batch_size).lock_()


def seal_store(root: str | Path, leaves: Mapping[Key, tuple[tuple[int, ...], torch.dtype]],
               batch_size: tuple[int, ...]) -> None:
    """Make files a writer streamed under ``root`` (one per key, at ``leaf_file``) a store: tensordict
    writes its ``meta.json`` and nothing else, since every leaf already sits where it belongs."""
    mapped = {k: MemoryMappedTensor.from_filename(leaf_file(root, k), dtype, shape)
              for k, (shape, dtype) in leaves.items()}
    TensorDict(mapped, batch_size=list(batch_size)).memmap_(root)


def allocate_store(root: str | Path, spec: TensorDict) -> TensorDict:
    """A new store shaped like ``spec`` (meta tensors are enough), mapped write-through. Files start as
    holes: ``diskspace.preallocate`` them before writing so that a full disk is an error, not SIGBUS."""
    return spec.memmap_like(str(root), existsok=False)


def open_writable(root: str | Path) -> TensorDict:
    """A partial store mapped write-through, for a build that resumes (sizes checked like open_store)."""
    open_store(root)  # sizes first: a shared mapping of a short file would extend it
    return TensorDict.load_memmap(root)


def sync(root: str | Path, spec: TensorDict | None = None) -> None:
    """fsync every leaf file: what was written through a shared mapping is on disk when this returns
    (on Linux, fsync of any descriptor writes the file's dirty mapped pages)."""
    for f in leaf_files(root, spec).values():
        fd = os.open(f, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

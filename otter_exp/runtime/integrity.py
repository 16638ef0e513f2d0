"""Content hashes, in one place: the keys of configs and the digests of the products the app writes.

Every product records a digest of each of its files when it is written: datasets (blake2b per memmap
file, in ``manifest.json``), feature caches (sha256 per array file, in ``meta.json``), checkpoints
(sha256 of the weights and optimizer files, in ``state.json``) and a run's final weights (in the run's
``products.json``). Checking them comes at two prices:

- **full** (``file_digest``): every byte streamed through the hash. Measured with
  ``benchmarks/bench_integrity.py`` (512 MiB in the page cache, the 2 shared cores at load average ~6):
  sha256 1.8-2.3 s per GB, blake2b 2.0-2.7 s per GB (sha256 uses the CPU's SHA instructions); a
  product read from a cold disk adds the disk's own read time.
- **cheap** (``stamp``): the size, the modification time and a sampled digest of ``SAMPLES`` blocks of
  ``SAMPLE_BYTES`` spread over the file (1 MiB read per file whatever its size): milliseconds.

``verify_on_reuse`` combines them: a run verifies a product fully when it first adopts it (and records
the product's stamps in its products.json); later reuses compare the stamps and verify fully again
only when a stamp changed. So a run never trains or evaluates on bytes that differ from those written,
unless the damage hides from the stamp (same size, same mtime, outside the sampled blocks) after the
run's own full check.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

CHUNK_BYTES = 1 << 24  # read size of a full digest
SAMPLES = 16  # sampled blocks per file of a stamp (first and last included)
SAMPLE_BYTES = 1 << 16

log = logging.getLogger(__name__)


class IntegrityError(RuntimeError):
    """A product's bytes differ from those recorded when it was written; the message names the file
    and the command that rebuilds it."""


def stable_hash(obj: Any, n: int = 10) -> str:
    """Hash of a JSON-able object, independent of key order (config keys, product keys)."""
    blob = json.dumps(obj, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:n]


def sources_hash(files, n: int, names: bool = True) -> str:
    """sha256 of several small files in the given order (source code: the world's version), with each
    file's name before its bytes when ``names``; the first ``n`` hex digits."""
    h = hashlib.sha256()
    for f in files:
        if names:
            h.update(Path(f).name.encode())
        h.update(Path(f).read_bytes())
    return h.hexdigest()[:n]


def hasher(algo: str):
    """A new hashlib object: ``blake2b`` is the datasets' 16-byte blake2b, else any hashlib name."""
    if algo == "blake2b":  # the datasets' digests (16 bytes)
        return hashlib.blake2b(digest_size=16)
    return hashlib.new(algo)


def file_digest(path: str | Path, algo: str = "sha256", n: int | None = None) -> str:
    """Hex digest of a file's bytes, streamed in CHUNK_BYTES chunks; the first ``n`` hex digits if set."""
    h = hasher(algo)
    with open(path, "rb") as f:
        while block := f.read(CHUNK_BYTES):
            h.update(block)
    return h.hexdigest()[:n]


def stamp(path: str | Path) -> dict[str, Any]:
    """Size, mtime and sampled digest of a file: what a cheap check compares."""
    path = Path(path)
    st = path.stat()
    size = st.st_size
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        span = max(size - SAMPLE_BYTES, 0)
        for i in range(SAMPLES):
            f.seek(span * i // (SAMPLES - 1))
            h.update(f.read(SAMPLE_BYTES))
    return {"bytes": size, "mtime_ns": st.st_mtime_ns, "sample": h.hexdigest()}


def stamps(files: Mapping[str, Path]) -> dict[str, dict[str, Any]]:
    return {name: stamp(p) for name, p in sorted(files.items())}


def changed_stamps(files: Mapping[str, Path], recorded: Mapping[str, Any] | None) -> list[str]:
    """Names of the files whose stamp differs from ``recorded`` (all of them when none is recorded)."""
    recorded = recorded or {}
    out = []
    for name, p in sorted(files.items()):
        try:
            now = stamp(p)
        except OSError:
            out.append(name)
            continue
        if recorded.get(name) != now:
            out.append(name)
    return out


def check_digests(files: Mapping[str, Path], digests: Mapping[str, str], *, algo: str, what: str,
                  fix: str, error: type[Exception] = IntegrityError) -> None:
    """Recompute every file's digest; raise ``error`` naming the first file that differs."""
    for name, p in sorted(files.items()):
        want = digests.get(name)
        if want is None:
            raise error(f"{what}: no digest recorded for {p}; {fix}")
        if not Path(p).is_file():
            raise error(f"{what} is damaged: {p} is missing; {fix}")
        got = file_digest(p, algo, len(want))
        if got != want:
            raise error(f"{what} is damaged: {p} has {algo} {got[:16]}..., recorded "
                        f"{want[:16]}... when it was written; {fix}")


def verify_on_reuse(files: Mapping[str, Path], recorded: Mapping[str, Any] | None,
                    full_check: Callable[[], None], *, fresh: bool = False, what: str = "") -> dict[str, Any]:
    """Run ``full_check`` unless the product was just written (``fresh``) or every file's stamp equals
    the recorded one; return the stamps to record. ``full_check`` raises on damage."""
    if not fresh and changed_stamps(files, recorded):
        nbytes = sum(os.path.getsize(p) for p in files.values())
        t0 = time.perf_counter()
        full_check()
        log.info("%s: verified %d files, %.2f GiB, against the content hashes recorded when written "
                 "(%.1f s)", what, len(files), nbytes / 2**30, time.perf_counter() - t0)
    return stamps(files)

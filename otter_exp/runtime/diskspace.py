"""Full disks as errors with a message, never as SIGBUS.

Why: a write through a memory map into a sparse file on a full disk cannot report ENOSPC; the kernel
kills the process with SIGBUS, with no message and no status. Files that are written through memory
maps are therefore allocated before the first write (``preallocate``), after a free-space check that
names what needs how much (``ensure_free``); plain writes that hit a full disk are turned into a
``DiskFullError`` naming the folder and the fix (``disk_full``).
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

FULL = (errno.ENOSPC, errno.EDQUOT)


class DiskFullError(OSError):
    """Not enough space for a product; the message names the folder, the sizes and the fix."""

    def __init__(self, message: str):
        super().__init__(errno.ENOSPC, message)

    def __str__(self) -> str:
        return self.strerror


def is_disk_full(e: BaseException) -> bool:
    return isinstance(e, OSError) and e.errno in FULL


def _gib(n: float) -> str:
    return f"{n / 2**30:.2f} GiB"


def free_bytes(path: str | Path) -> int:
    """Free bytes for this user on the filesystem holding ``path`` (or its nearest existing parent)."""
    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def disk_full(path: str | Path, what: str, fix: str) -> DiskFullError:
    """The error for a write of ``what`` under ``path`` that hit a full disk."""
    return DiskFullError(f"disk full while writing {what} under {path} ({_gib(free_bytes(path))} free); "
                         f"{fix}")


def ensure_free(path: str | Path, need: int, what: str, fix: str) -> None:
    """Refuse before writing when ``need`` more bytes do not fit where ``path`` lives."""
    free = free_bytes(path)
    if need > free:
        raise DiskFullError(f"{what} needs {_gib(need)} under {path}, {_gib(free)} are free; {fix}")


def preallocate(file: str | Path, what: str, fix: str) -> None:
    """Allocate every block of ``file`` (of its current size) now, so that later writes through a
    memory map cannot hit a full disk. Filesystems without fallocate are left as they are."""
    with open(file, "r+b") as f:
        size = os.fstat(f.fileno()).st_size
        try:
            os.posix_fallocate(f.fileno(), 0, size)
        except OSError as e:
            if is_disk_full(e):
                raise disk_full(Path(file).parent, what, fix) from None
            if e.errno not in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                raise

"""Exclusive locks on a run directory or on a shared product being built, naming their holder.

Why: two identical commands at once used to write one run directory together (a crash, interleaved
rows in ``metrics.csv``, one process deleting the other's checkpoint being written). A lock is a file
locked with ``flock`` for as long as its holder lives, holding the holder's pid, host, start time and
command, so that a refusal or a wait can say who holds it. The kernel (or the NFS lock manager) drops
the lock when its holder dies, however it dies, so a lock left by a killed process is taken over at
once, and the new holder says whose it was. On a filesystem without ``flock`` the file alone is the
lock (created exclusively); there, a lock whose holder ran on this host and whose pid is gone is stale
and taken over.

Locks are taken only by writers: reusing a complete product takes none, so a read-only ``data_root``
holding complete products is usable.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

logger = logging.getLogger(__name__)

RUN_LOCK = ".lock"  # in the run directory
_NO_FLOCK = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)


class LockHeld(RuntimeError):
    """Another live process holds the lock (refused instead of waiting)."""

    def __init__(self, path: Path, what: str, holder: Holder | None, hint: str):
        self.path, self.holder = Path(path), holder
        who = holder.describe() if holder else "another process (its lock file names no holder yet)"
        super().__init__(f"{what} is in use by {who} (lock {path}); {hint}")


@dataclass
class Holder:
    pid: int
    host: str
    started: float  # epoch seconds
    command: str

    @classmethod
    def me(cls) -> Holder:
        return cls(os.getpid(), socket.gethostname(), time.time(), " ".join(sys.argv)[:300])

    def describe(self) -> str:
        when = time.strftime("%Y-%m-%d %H:%M:%S %Z", time.localtime(self.started))
        return f"pid {self.pid} on {self.host} (started {when}; command: {self.command})"

    def alive(self) -> bool | None:
        """True/False for a holder on this host, None for one on another host (cannot be told)."""
        if self.host != socket.gethostname():
            return None
        return pid_alive(self.pid)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


def _parse(text: str) -> Holder | None:
    try:
        return Holder(**json.loads(text))
    except (ValueError, TypeError):
        return None  # empty (a holder killed between create and write) or foreign


def read_holder(path: str | Path) -> Holder | None:
    try:
        return _parse(Path(path).read_text())
    except OSError:
        return None


class FileLock:
    """``with FileLock(path, what).acquire(wait=...)`` holds the lock for the block.

    ``wait=False`` raises ``LockHeld`` (naming the holder) if a live process holds it; ``wait=True``
    polls every ``poll`` seconds, logging the holder once. ``took_over`` is the previous holder when
    the lock was left by a process that is gone."""

    def __init__(self, path: str | Path, what: str, *, hint: str = "wait for it to finish or stop it",
                 log: Callable[[str], None] | None = None, poll: float = 2.0):
        self.path, self.what, self.hint, self.poll = Path(path), what, hint, poll
        self.log = log or logger.info
        self.fd: int | None = None
        self.took_over: Holder | None = None
        self._flock = True

    # -- acquire / release ------------------------------------------------------------------------
    def acquire(self, wait: bool) -> FileLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        told = False
        while True:
            got, holder = self._try_once()
            if got:
                if holder is not None and holder.pid != os.getpid():
                    self.took_over = holder
                    self.log(f"lock: took over {self.path}, left by {holder.describe()}, which is gone")
                self._write_holder()
                return self
            if not wait:
                raise LockHeld(self.path, self.what, holder, self.hint)
            if not told:
                who = holder.describe() if holder else "another process"
                self.log(f"lock: waiting for {who}, which holds {self.what} ({self.path})")
                told = True
            time.sleep(self.poll)

    def _try_once(self) -> tuple[bool, Holder | None]:
        """(acquired, the holder named in the file: the previous one if acquired, else the current)."""
        if not self._flock:
            return self._try_exclusive()
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False, read_holder(self.path)
        except OSError as e:
            os.close(fd)
            if e.errno not in _NO_FLOCK:
                raise
            self._flock = False  # this filesystem has no flock: the file alone is the lock
            return self._try_exclusive()
        try:
            same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # released and unlinked between our open and flock: lock the new file
            os.close(fd)
            return self._try_once()
        self.fd = fd
        return True, _parse(os.pread(fd, 4096, 0).decode(errors="replace"))

    def _try_exclusive(self) -> tuple[bool, Holder | None]:
        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
            return True, None
        except FileExistsError:
            holder = read_holder(self.path)
        stale = holder is not None and holder.alive() is False
        if not stale:
            return False, holder
        self.log(f"lock: {self.path} names {holder.describe()}, which is gone: taking it over")
        self.path.unlink(missing_ok=True)
        got, _ = self._try_exclusive()
        return got, holder if got else read_holder(self.path)

    def _write_holder(self) -> None:
        self.holder = Holder.me()
        data = json.dumps(asdict(self.holder)).encode()
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, data, 0)

    def release(self) -> None:
        """Remove the lock file (while still holding it) and unlock."""
        if self.fd is None:
            return
        try:
            if self._flock or (read_holder(self.path) or Holder(0, "", 0, "")).pid == os.getpid():
                self.path.unlink(missing_ok=True)
        finally:
            os.close(self.fd)  # drops the flock
            self.fd = None

    def __enter__(self) -> FileLock:
        if self.fd is None:
            raise RuntimeError("FileLock used as a context manager before acquire()")
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def run_lock(run_dir: str | Path, log: Callable[[str], None] | None = None) -> FileLock:
    """The run directory's lock, refused (not waited for) when another live process holds it."""
    run_dir = Path(run_dir)
    return FileLock(run_dir / RUN_LOCK, f"run directory {run_dir}", log=log,
                    hint="two processes cannot write one run: wait for that one to finish, or stop it "
                         "(a rerun then resumes)").acquire(wait=False)


def product_lock(product: str | Path, log: Callable[[str], None] | None = None) -> FileLock:
    """The lock for building ``product`` (a dataset or cache directory), next to it; waited for, so
    that a second run of a sweep reuses what the first builds."""
    product = Path(product)
    return FileLock(product.parent / f".{product.name}.lock", f"the build of {product}",
                    log=log).acquire(wait=True)


def is_own_or_dead(pid: int, host: str) -> bool:
    """Whether a temporary file tagged (host, pid) may be removed by this process: it is this
    process's own, or its writer ran on this host and is gone."""
    if host != socket.gethostname():
        return False
    return pid == os.getpid() or not pid_alive(pid)

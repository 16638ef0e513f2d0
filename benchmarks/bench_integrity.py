"""What verifying a product costs: seconds per GB of a full content check, and of a cheap stamp.

    python -m benchmarks.bench_integrity [--mib 512] [--repeats 3]

Writes one file of random bytes into a temporary directory and times ``integrity.file_digest`` with
sha256 (feature caches, checkpoints, final weights) and blake2b (datasets), and ``integrity.stamp``
(size, mtime and 16 sampled blocks: what a run compares on every later reuse). The file was just
written, so it is read from the page cache: the figures are the hashing cost; a product read from a
cold disk adds the disk's own read time per GB on top.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from benchmarks.common import load, machine, table
from otter_exp.runtime.integrity import file_digest, stamp


def _best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--mib", type=int, default=512, help="size of the test file")
    p.add_argument("--repeats", type=int, default=3, help="timings per row (the best is kept)")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "product.bin"
        with open(f, "wb") as out:
            for _ in range(a.mib):
                out.write(os.urandom(1 << 20))
        gb = a.mib / 1024
        rows = []
        for algo in ("sha256", "blake2b"):
            s = _best(lambda algo=algo: file_digest(f, algo), a.repeats)
            rows.append({"check": f"full ({algo})", "seconds": f"{s:.3f}", "s_per_GB": f"{s / gb:.2f}"})
        s = _best(lambda: stamp(f), a.repeats)
        rows.append({"check": "cheap stamp", "seconds": f"{s:.4f}", "s_per_GB": f"{s / gb:.4f}"})
    print(f"{machine()}; {load()}; file of {a.mib} MiB in the page cache")
    print(table(rows, ["check", "seconds", "s_per_GB"]))


if __name__ == "__main__":
    main()

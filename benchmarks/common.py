"""Helpers shared by the benchmarks: time a callable, read peak memory, describe the machine. (The app's
config is composed with ``otter_exp.config.compose``.)"""

from __future__ import annotations

import os
import platform
import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]


def time_call(fn: Callable[[], object], repeats: int, warmup: int = 3) -> dict:
    """Median and mean wall time of fn() in milliseconds, and the median CPU time of this thread
    (``cpu_median_ms``): on a shared machine wall time includes the time other jobs held the core,
    CPU time does not (it still includes their cache and memory-bandwidth contention)."""
    for _ in range(warmup):
        fn()
    times, cpu = [], []
    for _ in range(repeats):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return {
        "median_ms": statistics.median(times),
        "mean_ms": statistics.fmean(times),
        "cpu_median_ms": statistics.median(cpu),
        "n": repeats,
    }


def peak_rss_mb() -> float:
    """Peak resident set size of this process (ru_maxrss is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def rss_parts_mb() -> dict[str, float]:
    """Current resident memory split as Linux reports it: anonymous (heap, tensors) and file-backed
    (mapped files, e.g. memmapped datasets: page cache, reclaimable, shared between processes)."""
    out = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, val = line.partition(":")
        if key in ("RssAnon", "RssFile", "RssShmem"):
            out[key] = int(val.split()[0]) / 1024
    return out


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (platform.processor() is empty on many Linuxes)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return (
        f"{cpu_model()}, {os.cpu_count()} cores, {torch.get_num_threads()} torch threads, {gpu}, "
        f"torch {torch.__version__}"
    )


def load() -> str:
    """The 1/5/15-minute load averages: the figures depend on what else the machine is running."""
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f}"


def table(rows: list[dict], columns: list[str]) -> str:
    """A plain fixed-width table."""
    cells = [[str(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(x[i]) for x in cells)) for i, c in enumerate(columns)]
    line = lambda xs: "  ".join(x.rjust(w) for x, w in zip(xs, widths))
    return "\n".join([line(columns), line(["-" * w for w in widths]), *map(line, cells)])


def run_grid(measure: Callable[..., dict], points) -> list[dict]:
    """Measure each point (a tuple of arguments), printing its row as it lands, then all rows with
    the load at the end (the machine is shared: rows printed early survive an interrupted run)."""
    rows = []
    for point in points:
        rows.append(measure(*point))
        print(table(rows[-1:], list(rows[-1])), flush=True)
    print(f"\nall rows ({load()}):")
    print(table(rows, list(rows[0])))
    return rows


def random_encoder_setup(encoder: str, threads: int):
    """(config, cameras, frozen encoder) of a benchmark: ``threads`` torch threads (0: torch's
    default), the composed config with seeded random encoder weights (no download, any machine)."""
    import torch

    from otter_exp.config import compose
    from otter_exp.models.encoders import build_encoder

    if threads:
        torch.set_num_threads(threads)
    cfg = compose([f"encoder={encoder}", "encoder.pretrained=none"], check=True)
    return cfg, sorted(cfg.data.cameras), build_encoder(cfg.encoder, cfg.ablation).eval()

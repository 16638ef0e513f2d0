"""Before/after: the closed-loop step of an earlier commit against the working tree, in one process.

    python -m benchmarks.bench_versions --base 976acab [--contexts 4,12] [--batches 1,8] [--repeats 100]

The base commit's ``otter_exp`` is extracted with ``git archive`` into a temporary directory and
imported as a separate package (``otter_base``), so both versions run side by side on the same
weights (the current policy's state dict loaded into the old one) and the same observations, their
calls alternated (A B, B A, ...) so that load changes hit both alike. Printed: median wall and CPU
time per step of each, the speedups, and the largest difference between their actions.
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import torch

from benchmarks.bench_inference import INSTRUCTION, build, observation
from benchmarks.common import REPO, load, machine, run_grid


def import_base(ref: str, into: Path):
    """The ``otter_exp`` package of commit ``ref`` as module ``otter_base`` (imports rewritten)."""
    blob = subprocess.run(["git", "archive", ref, "otter_exp"], cwd=REPO, check=True, capture_output=True)
    with tarfile.open(fileobj=io.BytesIO(blob.stdout)) as tar:
        tar.extractall(into, filter="data")
    (into / "otter_exp").rename(into / "otter_base")
    for path in (into / "otter_base").rglob("*.py"):
        text = path.read_text()
        path.write_text(re.sub(r"\botter_exp\b", "otter_base", text))
    sys.path.insert(0, str(into))
    return importlib.import_module("otter_base.models.policy"), importlib.import_module(
        "otter_base.models.encoders"
    )


def compare(base_policy, base_encoders, encoder: str, context: int, batch: int, repeats: int) -> dict:
    cfg, enc, new = build(encoder, context)
    old_enc = base_encoders.build_encoder(cfg.encoder, cfg.ablation).eval()
    old_enc.load_state_dict(enc.state_dict())
    old = base_policy.OtterPolicy(
        cfg.policy, cfg.ablation, enc.feature_dim, list(cfg.data.cameras), enc.grid, old_enc
    ).eval()
    old.load_state_dict(new.state_dict())
    gen = torch.Generator().manual_seed(0)
    frames = [observation(cfg, batch, gen) for _ in range(8)]
    pols = {"before": old, "after": new}
    for pol in pols.values():
        pol.reset([INSTRUCTION] * batch)
        for i in range(context + 2):  # a full, sliding window
            pol.select_action(frames[i % 8])
    wall = {k: [] for k in pols}
    cpu = {k: [] for k in pols}
    diff = 0.0
    for i in range(repeats):
        order = ("before", "after") if i % 2 == 0 else ("after", "before")
        acts = {}
        for name in order:
            c0, t0 = time.thread_time(), time.perf_counter()
            acts[name] = pols[name].select_action(frames[i % 8])
            wall[name].append((time.perf_counter() - t0) * 1e3)
            cpu[name].append((time.thread_time() - c0) * 1e3)
        diff = max(diff, float((acts["before"] - acts["after"]).abs().max()))
    w = {k: statistics.median(v) for k, v in wall.items()}
    c = {k: statistics.median(v) for k, v in cpu.items()}
    return {
        "encoder": encoder,
        "T": context,
        "batch": batch,
        "before ms": f"{w['before']:.2f}",
        "after ms": f"{w['after']:.2f}",
        "after Hz": f"{1e3 / w['after']:.0f}",
        "x wall": f"{w['before'] / w['after']:.2f}",
        "before cpu ms": f"{c['before']:.2f}",
        "after cpu ms": f"{c['after']:.2f}",
        "x cpu": f"{c['before'] / c['after']:.2f}",
        "max action diff": f"{diff:.1e}",
        "load": f"{os.getloadavg()[0]:.2f}",
    }


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, help="the earlier commit (e.g. 976acab)")
    ap.add_argument("--encoder", default="emb_small")
    ap.add_argument("--contexts", default="4,12")
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--repeats", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"machine: {machine()}; {load()}; base {args.base}")
    with tempfile.TemporaryDirectory() as tmp:
        base_policy, base_encoders = import_base(args.base, Path(tmp))
        contexts, batches = map(int, args.contexts.split(",")), list(map(int, args.batches.split(",")))
        points = [(t, b) for t in contexts for b in batches]
        return run_grid(
            lambda t, b: compare(base_policy, base_encoders, args.encoder, t, b, args.repeats), points
        )


if __name__ == "__main__":
    main()

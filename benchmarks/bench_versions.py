"""Before/after: the closed-loop step of an earlier commit against the working tree, in one process.

    python -m benchmarks.bench_versions --base 976acab [--contexts 4,12] [--batches 1,8] [--repeats 100]
    python -m benchmarks.bench_versions --base 04924e2 --train [--batches 64] [--repeats 30] [--threads 2]

The base commit's ``otter_exp`` is extracted with ``git archive`` into a temporary directory and
imported as a separate package (``otter_base``), so both versions run side by side on the same
weights (the current policy's state dict loaded into the old one) and the same observations, their
calls alternated (A B, B A, ...) so that load changes hit both alike. Printed: median wall and CPU
time per step of each, the speedups, and the largest difference between their actions. With
``--train`` the timed call is one cached training step instead (forward, backward, clip, AdamW) on
batches drawn once from a synthetic dataset's feature cache; printed next to the times is the largest
difference between the two versions' losses on the first batches, from the same weights.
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
    for name in [m for m in sys.modules if m == "otter_base" or m.startswith("otter_base.")]:
        del sys.modules[name]  # an earlier call's copy, whose folder is gone
    for path in (into / "otter_base").rglob("*.py"):
        text = path.read_text()
        path.write_text(re.sub(r"\botter_exp\b", "otter_base", text))
    sys.path.insert(0, str(into))
    return importlib.import_module("otter_base.models.policy"), importlib.import_module(
        "otter_base.models.encoders"
    )


def alternate(call, repeats: int) -> tuple[dict, dict]:
    """``call(name, i)`` for "before" and "after", alternated (A B, B A, ...) ``repeats`` times ->
    the median wall and CPU milliseconds of each (CPU: the calling thread's)."""
    wall: dict[str, list] = {"before": [], "after": []}
    cpu: dict[str, list] = {"before": [], "after": []}
    for i in range(repeats):
        for name in (("before", "after") if i % 2 == 0 else ("after", "before")):
            c0, t0 = time.thread_time(), time.perf_counter()
            call(name, i)
            wall[name].append((time.perf_counter() - t0) * 1e3)
            cpu[name].append((time.thread_time() - c0) * 1e3)
    return ({k: statistics.median(v) for k, v in wall.items()},
            {k: statistics.median(v) for k, v in cpu.items()})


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
    diff, acts = 0.0, {}  # acts: the current pair's actions

    def act(name: str, i: int) -> None:
        nonlocal diff
        acts[name] = pols[name].select_action(frames[i % 8])
        if len(acts) == 2:
            diff = max(diff, float((acts.pop("before") - acts.pop("after")).abs().max()))

    w, c = alternate(act, repeats)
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


def train_batches(cfg, enc, batch: int, count: int) -> list[dict]:
    """``count`` training batches of ``batch`` windows from a small synthetic dataset's fp32 cache."""
    from benchmarks.bench_train import make_dataset
    from otter_exp.data.batches import BatchSource
    from otter_exp.data.cache import build_cache

    cams = sorted(cfg.data.cameras)
    with tempfile.TemporaryDirectory() as tmp:
        ds = make_dataset(Path(tmp), cams, int(cfg.encoder.image_size), episodes=6, length=30)
        cache = build_cache(enc, ds, root=tmp, encoder_name=cfg.encoder.name, readout=enc.readout,
                            views=1, augment=None, progress=False, log=lambda *_: None)
        texts = sorted(set(ds.instructions))
        with torch.no_grad():
            text = enc.encode_text(texts)
        source = BatchSource(ds, batch_size=batch, text=text, text_instructions=texts, cache=cache,
                             context=int(cfg.policy.context), horizon=int(cfg.policy.horizon), cameras=cams)
        gen = torch.Generator().manual_seed(0)
        return [source.next(gen) for _ in range(count)]


def compare_train(base_policy, base_encoders, encoder: str, context: int, batch: int, repeats: int) -> dict:
    from otter_exp.training.optim import make_optimizer

    cfg, enc, new = build(encoder, context)
    old = base_policy.OtterPolicy(
        cfg.policy, cfg.ablation, enc.feature_dim, list(cfg.data.cameras), enc.grid, None
    )
    new = type(new)(cfg.policy, cfg.ablation, enc.feature_dim, list(cfg.data.cameras), enc.grid, None)
    old.load_state_dict(new.state_dict())
    batches = train_batches(cfg, enc, batch, 4)
    pols = {"before": old.train(), "after": new.train()}
    with torch.no_grad():  # the same weights and batches: the losses agree to float rounding
        diff = max(abs(float(old(b)[0]) - float(new(b)[0])) for b in batches)
    opts = {k: make_optimizer(p, cfg.train) for k, p in pols.items()}

    def step(name: str, b: dict) -> None:
        loss, _ = pols[name](b)
        opts[name].zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(pols[name].parameters(), 1.0)
        opts[name].step()

    for name in pols:  # warm-up
        step(name, batches[0])
    w, c = alternate(lambda name, i: step(name, batches[i % len(batches)]), repeats)
    return {
        "encoder": encoder,
        "T": context,
        "batch": batch,
        "before ms": f"{w['before']:.1f}",
        "after ms": f"{w['after']:.1f}",
        "after samples/s": f"{batch * 1e3 / w['after']:.0f}",
        "x wall": f"{w['before'] / w['after']:.2f}",
        "x cpu": f"{c['before'] / c['after']:.2f}",
        "max loss diff": f"{diff:.1e}",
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
    ap.add_argument("--train", action="store_true", help="time a cached training step, not a closed-loop one")
    args = ap.parse_args(argv)
    if args.train and args.batches == "1,8":
        args.batches = "64"
    if args.train and args.contexts == "4,12":
        args.contexts = "4"
    torch.set_num_threads(args.threads)
    print(f"machine: {machine()}; {load()}; base {args.base}")
    with tempfile.TemporaryDirectory() as tmp:
        base_policy, base_encoders = import_base(args.base, Path(tmp))
        contexts, batches = map(int, args.contexts.split(",")), list(map(int, args.batches.split(",")))
        points = [(t, b) for t in contexts for b in batches]
        fn = compare_train if args.train else compare
        return run_grid(lambda t, b: fn(base_policy, base_encoders, args.encoder, t, b, args.repeats), points)


if __name__ == "__main__":
    main()

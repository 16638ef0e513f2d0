"""Training throughput: samples/s with the feature cache against re-encoding frames at every step.

    python -m benchmarks.bench_train [--encoder vitb32] [--steps 5] [--threads 1] [--profile]

Both paths run the same policy, optimizer and window sampler on the same dataset in this process.
Cached: the trainer's BatchSource reads one of K augmented fp16 views per frame from the cache built by
``data.cache.build_cache``. Re-encoding (what the public OTTER training does): the BatchSource reads
pixels, augments them, and the frozen encoder encodes B x T x cameras images at every step. A sample
is one T-step window. The dataset is synthetic (random frames): throughput does not depend on content.
The cache is built twice, in float32 and in bf16 (``train.cache_precision``), and both rates printed.
With ``--profile`` the cached path's step is also split into its phases (batch assembly, forward,
backward, clip + optimizer) and the torch profiler's top operators are printed.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import load, machine, peak_rss_mb, random_encoder_setup, table
from otter_exp.data.augment import Augment, AugmentParams
from otter_exp.data.batches import BatchSource
from otter_exp.data.cache import build_cache
from otter_exp.data.dataset import DatasetWriter, DemoDataset, synthetic_episode
from otter_exp.factories import make_policy
from otter_exp.training.optim import make_optimizer

INSTRUCTIONS = ["put the red cube in the black bowl", "put the blue sphere in the gray plate"]


def make_dataset(root: Path, cameras: list[str], image_size: int, episodes: int, length: int) -> DemoDataset:
    rng = np.random.default_rng(0)
    with DatasetWriter(root / "demos", cameras=cameras, image_size=image_size) as w:
        for i in range(episodes):
            w.add_episode(
                synthetic_episode(
                    rng,
                    length=length,
                    cameras=cameras,
                    image_size=image_size,
                    instruction=INSTRUCTIONS[i % 2],
                )
            )
        w.finalize()
    return DemoDataset.open(root / "demos")


def step_fn(policy, opt, source, encoder, gen, cameras, reencode: bool):
    def step():
        batch = source.next(gen)
        if reencode:
            with torch.no_grad():
                for cam in cameras:
                    px = batch.pop(("pixels", cam))  # (B, T, H, W, 3) uint8, augmented
                    b, t = px.shape[:2]
                    feats = encoder.encode_image(encoder.preprocess(px.flatten(0, 1)))
                    batch[("patches", cam)] = feats["patches"].unflatten(0, (b, t))  # (B, T, N, D)
                    batch[("cls", cam)] = feats["cls"].unflatten(0, (b, t))  # (B, T, D)
        loss, _ = policy(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        opt.step()

    return step


def phases(policy, opt, source, gen, steps: int) -> dict[str, float]:
    """Mean ms per cached training step in each phase (same work as ``step_fn``'s cached path)."""
    total = {"batch": 0.0, "forward": 0.0, "backward": 0.0, "clip+optimizer": 0.0}
    for _ in range(steps):
        t0 = time.perf_counter()
        batch = source.next(gen)
        t1 = time.perf_counter()
        loss, _ = policy(batch)
        t2 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t3 = time.perf_counter()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        opt.step()
        t4 = time.perf_counter()
        for k, dt in zip(total, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            total[k] += dt * 1e3 / steps
    return total


def profile_ops(step, steps: int, rows: int = 15) -> str:
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            step()
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def measure(step, batch_size: int, steps: int) -> float:
    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return batch_size * steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--encoder", default="vitb32")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64, help="batch of the cached path (the paper's 64)")
    ap.add_argument("--reencode-batch", type=int, default=4, help="re-encoding is slow: a small batch")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--length", type=int, default=30)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--profile", action="store_true", help="phases and top operators of the cached step")
    args = ap.parse_args(argv)
    cfg, cams, enc = random_encoder_setup(args.encoder, args.threads)
    policy = make_policy(cfg, enc)
    opt = make_optimizer(policy, cfg.train)
    aug = AugmentParams.from_train_cfg(cfg.train)
    print(f"machine: {machine()}; {load()}")
    with tempfile.TemporaryDirectory() as tmp:
        ds = make_dataset(Path(tmp), cams, int(cfg.encoder.image_size), args.episodes, args.length)
        cache_s, caches = {}, {}
        for precision in ("fp32", "bf16"):  # the cache stage's two precisions (train.cache_precision)
            t0 = time.perf_counter()
            caches[precision] = build_cache(
                enc,
                ds,
                root=tmp,
                encoder_name=cfg.encoder.name,
                readout=enc.readout,
                views=int(cfg.train.cache_views),
                augment=aug,
                progress=False,
                log=lambda *_: None,
                precision=precision,
            )
            cache_s[precision] = time.perf_counter() - t0
        cache = caches["fp32"]
        with torch.no_grad():
            text = enc.encode_text(sorted(set(ds.instructions)))
        common = dict(context=int(cfg.policy.context), horizon=int(cfg.policy.horizon), cameras=cams)
        gen = torch.Generator().manual_seed(0)
        rows = []
        for name, reencode, bs in (
            ("cached", False, args.batch),
            ("cached", False, args.reencode_batch),
            ("re-encode", True, args.reencode_batch),
        ):
            source = BatchSource(
                ds,
                batch_size=bs,
                text=text,
                text_instructions=sorted(set(ds.instructions)),
                cache=None if reencode else cache,
                augment=Augment(aug) if reencode else None,
                **common,
            )
            step = step_fn(policy, opt, source, enc, gen, cams, reencode)
            sps = measure(step, bs, args.steps)
            rows.append({"path": name, "batch": bs, "samples/s": sps})
            if args.profile and not reencode and bs == args.batch:
                ms = phases(policy, opt, source, gen, args.steps)
                print(
                    f"cached step at batch {bs}, ms per phase: "
                    + ", ".join(f"{k} {v:.0f}" for k, v in ms.items())
                )
                print(profile_ops(step, args.steps))
    cached = max(r["samples/s"] for r in rows if r["path"] == "cached")
    slow = next(r["samples/s"] for r in rows if r["path"] == "re-encode")
    for r in rows:
        r["samples/s"] = f"{r['samples/s']:.2f}"
    print(table(rows, ["path", "batch", "samples/s"]))
    images = len(ds) * len(cams) * int(cfg.train.cache_views)
    for precision, sec in cache_s.items():
        print(
            f"cache build, {precision}: {images} images in {sec:.1f} s ({images / sec:.1f} img/s), "
            f"{caches[precision].nbytes / 2**20:.1f} MiB for {len(ds)} frames x {len(cams)} cameras "
            f"x {cfg.train.cache_views} views"
        )
    a, b = (caches[p].patches[cams[0]].float() for p in ("fp32", "bf16"))
    rel = ((a - b).norm(dim=-1) / a.norm(dim=-1).clamp_min(1e-12)).mean().item()
    print(f"bf16 cache: {cache_s['fp32'] / cache_s['bf16']:.2f}x the fp32 build's rate, patch features "
          f"{rel:.2%} from fp32's (mean relative L2; random weights)")
    print(f"speedup of the cache: {cached / slow:.0f}x (best cached batch against re-encoding)")
    print(f"peak RSS {peak_rss_mb():.0f} MB; {load()}")
    return {"speedup": cached / slow, "rows": rows, "cache_bf16_x": cache_s["fp32"] / cache_s["bf16"]}


if __name__ == "__main__":
    main()

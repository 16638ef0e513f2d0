"""Per-step inference latency: our incremental path against the naive step of the public code.

    python -m benchmarks.bench_inference [--threads 1,0] [--contexts 12,4] [--seconds 3]

Ours: the instruction is encoded once per episode (at reset), each new frame once (only the output
the policy reads), and the causal transformer advances by one token with a KV cache (recomputed from
cached step tokens once the window slides). Naive (``naive="tokens"``): the public OTTER inference,
``OtterInference.__call__`` -> ``OTTER.forward_inference``: every step re-encodes and re-pools the
instruction, encodes the new frame into a step token, appends it to a window of step tokens and reruns
the transformer over the whole window. Naive-features (``naive="features"``): keeps frame features
instead of step tokens and reruns extraction and pooling of all T steps too. Naive-window
(``naive="frames"``): keeps raw frames and re-encodes all T of them every step (a policy that keeps
images as its history, or the public code's training-time forward); run for the encoders in
``--window-encoders`` only (at vitb32 one such step encodes 2 x T x batch images). All paths run in
this process, on the same weights, observations and kernels, for the embedded default and for
ViT-B/32 (random weights; speed does not depend on the weights), at batch 1 and 8, with 2 cameras,
for each context length T and torch thread count asked for.

Columns: ms/step (median wall time) and Hz of each path, the ratios, our step's median CPU time and
the naive/ours ratio of CPU times (steadier than wall time on a shared machine), and a breakdown of
our step measured on the same inputs: the image encoder alone (both cameras in one call computing the
output the policy reads, as the policy does), the window recompute of the transformer alone, and the
share of the step spent outside the image encoder (from CPU times: 1 - encoder / step).
"""

from __future__ import annotations

import argparse
import time

import torch

from benchmarks.common import compose, load, machine, table, time_call
from otter_exp.models.encoders import build_encoder
from otter_exp.models.policy import OtterPolicy

INSTRUCTION = "put the red cube in the black bowl"


def build(encoder_option: str, context: int | None = None):
    over = [f"encoder={encoder_option}", "encoder.pretrained=none"]
    if context:
        over.append(f"policy.context={context}")
    cfg = compose(over)
    enc = build_encoder(cfg.encoder, cfg.ablation).eval()
    policy = OtterPolicy(
        cfg.policy, cfg.ablation, enc.feature_dim, list(cfg.data.cameras), enc.grid, enc
    ).eval()
    return cfg, enc, policy


def observation(cfg, batch: int, gen: torch.Generator) -> dict:
    s = cfg.encoder.image_size
    obs = {
        ("pixels", cam): torch.randint(0, 256, (batch, s, s, 3), dtype=torch.uint8, generator=gen)
        for cam in cfg.data.cameras
    }
    obs["proprio"] = torch.cat(
        [torch.rand(batch, 3, generator=gen), torch.tensor([1.0, 0, 0, 0, 1, 0, 0.5]).expand(batch, 7)], dim=1
    )
    return obs


def repeats_for(fn, seconds: float, lo: int = 3, hi: int = 40) -> int:
    """How many timed calls fit in ``seconds``, judged from one call (slow paths get fewer)."""
    t0 = time.perf_counter()
    fn()
    one = time.perf_counter() - t0
    return max(lo, min(hi, int(seconds / max(one, 1e-6))))


def bench(encoder_option: str, batch: int, context: int, seconds: float, window: bool) -> dict:
    cfg, enc, policy = build(encoder_option, context)
    t = cfg.policy.context
    gen = torch.Generator().manual_seed(0)
    frames = [observation(cfg, batch, gen) for _ in range(8)]
    out = {}
    paths = [("ours", False), ("naive", "tokens"), ("naive_features", "features")]
    paths += [("naive_window", "frames")] if window else []
    with torch.inference_mode():
        for name, naive in paths:
            policy.reset([INSTRUCTION] * batch, naive=naive)
            step = iter(range(10**9))

            def act(step=step):
                policy.select_action(frames[next(step) % len(frames)])

            for _ in range(t):  # fill the context window first: every path runs at full T
                act()
            n = repeats_for(act, seconds)
            timed = time_call(act, repeats=n, warmup=1)
            out[name], out[name + "_cpu"] = timed["median_ms"], timed["cpu_median_ms"]
            if name == "ours":  # the same policy state, for the breakdown
                ep = policy._episode  # full: the recompute sees no padding

                def window(ep=ep):
                    policy.transformer(ep.tokens, None, only=ep.n - 1)

                out["transformer"] = time_call(window, repeats=n, warmup=1)["median_ms"]
        pix = torch.cat([frames[0][("pixels", c)] for c in policy.cameras])  # (C * B, S, S, 3)

        def encode():
            enc.encode_image(pix, keys=(policy.frame_key,))

        n = repeats_for(encode, seconds)
        timed = time_call(encode, repeats=n, warmup=1)
        out["image_enc"], out["image_enc_cpu"] = timed["median_ms"], timed["cpu_median_ms"]
    return out


def row(encoder: str, batch: int, context: int, threads: int, r: dict) -> dict:
    ours = r["ours"]
    out = {
        "encoder": encoder,
        "T": context,
        "batch": batch,
        "threads": threads,
        "ours ms": f"{ours:.2f}",
        "ours Hz": f"{1e3 / ours:.0f}",
        "ours cpu ms": f"{r['ours_cpu']:.2f}",
        "naive ms": f"{r['naive']:.2f}",
        "x naive": f"{r['naive'] / ours:.2f}",
        "x naive cpu": f"{r['naive_cpu'] / r['ours_cpu']:.2f}",
        "naive-feat ms": f"{r['naive_features']:.2f}",
        "x feat": f"{r['naive_features'] / ours:.2f}",
        "naive-window ms": f"{r['naive_window']:.1f}" if "naive_window" in r else "-",
        "x window": f"{r['naive_window'] / ours:.1f}" if "naive_window" in r else "-",
        "image enc ms": f"{r['image_enc']:.2f}",
        "transformer ms": f"{r['transformer']:.2f}",
        "outside enc": f"{max(0.0, 1 - r['image_enc_cpu'] / r['ours_cpu']):.0%}",
    }
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--encoders", default="emb_small,vitb32")
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--contexts", default="12,4", help="context lengths T (the paper: 12 real, 4 sim)")
    ap.add_argument("--threads", default="1,0", help="torch thread counts to run (0: torch's default)")
    ap.add_argument("--seconds", type=float, default=3.0, help="time budget per measured path")
    ap.add_argument("--window-encoders", default="emb_small", help="encoders that run naive-window")
    args = ap.parse_args(argv)
    default_threads = torch.get_num_threads()
    print(f"machine: {machine()}; {load()}")
    rows = []
    for th in map(int, args.threads.split(",")):
        torch.set_num_threads(th or default_threads)
        for e in args.encoders.split(","):
            for t in map(int, args.contexts.split(",")):
                for b in map(int, args.batches.split(",")):
                    r = bench(e, b, t, args.seconds, e in args.window_encoders.split(","))
                    rows.append(row(e, b, t, torch.get_num_threads(), r))
                    print(table(rows[-1:], list(rows[-1])), flush=True)
    print(f"\nall rows ({load()}):")
    print(table(rows, list(rows[0])))
    return rows


if __name__ == "__main__":
    main()

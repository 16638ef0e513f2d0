"""Per-step inference latency: our incremental path against the naive step of the public code.

    python -m benchmarks.bench_inference [--steps 40]

Ours: the instruction is encoded once per episode (at reset), each new frame once, and the causal
transformer advances by one token with a KV cache (recomputed from cached step tokens once the window
slides). Naive: every step re-encodes the instruction and the new frame and reruns extraction, pooling
and the whole T-step window. Naive-window: as naive, and the window's T frames are re-encoded too (a
policy that keeps images, not features, as its history). Both run in this process, on the same
weights and observations, for the embedded default and for ViT-B/32 (random weights), at batch 1 and 8,
with 2 cameras. The share of our step spent outside the image encoder is measured by timing the image
encoder alone on the same frames.
"""

from __future__ import annotations

import argparse

import torch

from benchmarks.common import compose, machine, table, time_call
from otter_exp.models.encoders import build_encoder
from otter_exp.models.policy import OtterPolicy

INSTRUCTION = "put the red cube in the black bowl"


def build(encoder_option: str):
    cfg = compose([f"encoder={encoder_option}", "encoder.pretrained=none"])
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


def bench(encoder_option: str, batch: int, steps: int) -> dict:
    cfg, enc, policy = build(encoder_option)
    gen = torch.Generator().manual_seed(0)
    frames = [observation(cfg, batch, gen) for _ in range(steps + 8)]
    out = {"encoder": encoder_option, "batch": batch}
    with torch.inference_mode():
        for name, naive in (("ours", False), ("naive", True), ("naive_window", "frames")):
            policy.reset([INSTRUCTION] * batch, naive=naive)
            it = iter(frames * 4)
            # Fill the context window first, so that both paths run at full T.
            for _ in range(cfg.policy.context):
                policy.select_action(next(it))
            out[name] = time_call(lambda it=it: policy.select_action(next(it)), repeats=steps)["median_ms"]

        def encode_frames():
            f = frames[0]
            for cam in cfg.data.cameras:
                enc.encode_image(enc.preprocess(f[("pixels", cam)]))

        out["image_enc"] = time_call(encode_frames, repeats=steps)["median_ms"]
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--encoders", default="emb_small,vitb32")
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {machine()}")
    rows = []
    for e in args.encoders.split(","):
        for b in map(int, args.batches.split(",")):
            r = bench(e, b, args.steps)
            rows.append(
                {
                    "encoder": e,
                    "batch": b,
                    "ours ms/step": f"{r['ours']:.2f}",
                    "ours Hz": f"{1e3 / r['ours']:.0f}",
                    "naive ms/step": f"{r['naive']:.2f}",
                    "naive Hz": f"{1e3 / r['naive']:.0f}",
                    "speedup": f"{r['naive'] / r['ours']:.1f}x",
                    "naive-window ms": f"{r['naive_window']:.1f}",
                    "speedup vs window": f"{r['naive_window'] / r['ours']:.1f}x",
                    "image enc ms": f"{r['image_enc']:.2f}",
                    "outside enc": f"{max(0.0, 1 - r['image_enc'] / r['ours']):.0%}",
                }
            )
            print(table(rows[-1:], list(rows[-1])), flush=True)
    print()
    print(table(rows, list(rows[0])))
    return rows


if __name__ == "__main__":
    main()

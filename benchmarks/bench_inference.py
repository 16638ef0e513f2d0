"""Per-step inference latency: our incremental path against the naive step of the public code.

    python -m benchmarks.bench_inference [--threads 1,0] [--contexts 12,4] [--seconds 3]

Ours: the instruction is encoded once per episode (``init_state``), each new frame once (only the
output the policy reads), and the causal transformer advances by one token with a KV cache
(``step``; with absolute time embeddings recomputed from cached step tokens once the window slides).
"ours_rope": the same weights with ``policy.time_embed=rope``, whose cache survives the slides (one
transformer token per step, always). The naive baselines are ``benchmarks/naive.py``'s: naive
(``"tokens"``), the public OTTER inference, ``OtterInference.__call__`` ->
``OTTER.forward_inference``: every step re-encodes and re-pools the instruction, encodes the new frame
into a step token, appends it to a window of step tokens and reruns the transformer over the whole
window. Naive-features (``"features"``): keeps frame features instead of step tokens and reruns
extraction and pooling of all T steps too. Naive-window (``"frames"``): keeps raw frames and
re-encodes all T of them every step (a policy that keeps images as its history, or the public code's
training-time forward); run for the encoders in ``--window-encoders`` only (at vitb32 one such step
encodes 2 x T x batch images). All paths run in this process, on the same weights, observations and
kernels, for the embedded default and for ViT-B/32 (random weights; speed does not depend on the
weights), at batch 1 and 8, with 2 cameras, for each context length T and torch thread count asked
for. Unless ``--no-bf16``, a bfloat16 copy of the policy (``set_inference_dtype``: encoder and
transformer in bf16) runs our path and the naive one, interleaved with the rest: "x fp32 cpu" is our
float32 step's CPU time over the bf16 one's.

Columns: ms/step (median wall time) and Hz of each path, the ratios, our step's median CPU time and
the naive/ours ratio of CPU times (steadier than wall time on a shared machine), and a breakdown of
our step measured on the same inputs: the image encoder alone (both cameras in one call computing the
output the policy reads, as the policy does), the window recompute of the transformer alone and
rope's one-token transformer step alone ("rope transformer", wall and CPU time), "rest":
our whole step given the frames' features instead of pixels (everything but the image encoder,
measured directly), and the share of the step spent outside the image encoder, rest / ours (CPU).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch

from benchmarks.common import load, machine, run_grid
from benchmarks.naive import NaiveLoop
from otter_exp.config import compose
from otter_exp.models.encoders import build_encoder
from otter_exp.models.policy import OtterPolicy

INSTRUCTION = "put the red cube in the black bowl"
BLOCK = 5  # consecutive calls per path in the interleaved timing


def build(encoder_option: str, context: int | None = None, time_embed: str = "absolute"):
    over = [f"encoder={encoder_option}", "encoder.pretrained=none", f"policy.time_embed={time_embed}"]
    if context:
        over.append(f"policy.context={context}")
    cfg = compose(over, check=True)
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


class OwnState:
    """A policy's closed loop with its own explicit state (``init_state`` / ``step``)."""

    def __init__(self, policy, batch: int):
        self.policy, self.state = policy, policy.init_state([INSTRUCTION] * batch)

    def select_action(self, obs):
        action, self.state = self.policy.step(obs, self.state)
        return action


def bench(
    encoder_option: str, batch: int, context: int, seconds: float, window: bool, bf16: bool = True
) -> dict:
    """All paths measured interleaved, in blocks of ``BLOCK`` consecutive calls per path (the order
    rotating), so that load changes during the run hit every path alike while each block runs with
    warm caches as a policy alone in its loop does (the first call of each block is not counted).
    Each path keeps its own closed-loop state, filled to a full, sliding window before timing. "ours_rope"
    is the same weights with ``policy.time_embed=rope`` (one transformer token per step, always)."""
    cfg, enc, policy = build(encoder_option, context)
    _, _, rope = build(encoder_option, context, "rope")
    rope.load_state_dict(policy.state_dict())
    rope.encoder = policy.encoder
    t = cfg.policy.context
    gen = torch.Generator().manual_seed(0)
    frames = [observation(cfg, batch, gen) for _ in range(8)]
    with torch.inference_mode():
        feats = []  # the frames' features, as a feature cache would give them
        for o in frames:
            f = policy.encode_frames({c: o[("pixels", c)] for c in policy.cameras}, 1)
            feats.append({(policy.frame_key, c): f[c] for c in policy.cameras} | {"proprio": o["proprio"]})
    paths = [("ours", OwnState(policy, batch), frames), ("rest", OwnState(policy, batch), feats)]
    paths += [("ours_rope", OwnState(rope, batch), frames)]
    paths += [("naive", NaiveLoop(policy, "tokens"), frames), ("naive_features", NaiveLoop(policy), frames)]
    paths += [("naive_window", NaiveLoop(policy, "frames"), frames)] if window else []
    if bf16:  # a bfloat16 copy (set_inference_dtype), timed interleaved with the float32 paths
        low = copy.deepcopy(policy).set_inference_dtype(torch.bfloat16)
        paths += [("ours_bf16", OwnState(low, batch), frames)]
        paths += [("naive_bf16", NaiveLoop(low, "tokens"), frames)]
    calls = {}
    for name, loop, inputs in paths:
        if isinstance(loop, NaiveLoop):
            loop.reset([INSTRUCTION] * batch)
        for i in range(t + 1):  # fill the context window first: every path runs at full T
            loop.select_action(inputs[i % len(inputs)])
        step = iter(range(10**9))
        calls[name] = lambda loop=loop, inputs=inputs, step=step: loop.select_action(
            inputs[next(step) % len(inputs)]
        )
    st = paths[0][1].state  # full: the recompute sees no padding
    n = st["step"].clamp(max=t)
    rope_state = paths[2][1].state
    one = torch.randn(batch, policy.token_width)
    pix = torch.cat([frames[0][("pixels", c)] for c in policy.cameras])  # (C * B, S, S, 3)
    with torch.inference_mode():
        calls["transformer"] = lambda: policy.transformer(st["tokens"], None, only=n - 1)
        kv = zip(rope_state["keys"].unbind(1), rope_state["values"].unbind(1))
        caches = [(k.clone(), v.clone()) for k, v in kv]
        calls["transformer_rope"] = lambda: rope.transformer.step(one, rope_state["step"], caches)
        calls["image_enc"] = lambda: enc.encode_image(pix, keys=(policy.frame_key,))
        one_s = 0.0
        for fn in calls.values():  # one warm-up call each, timed, sizes the run
            t0 = time.perf_counter()
            fn()
            one_s += time.perf_counter() - t0
        n_blocks = max(2, min(10, int(seconds * len(calls) / max(one_s * BLOCK, 1e-6))))  # blocks per path
        wall = {k: [] for k in calls}
        cpu = {k: [] for k in calls}
        names = list(calls)
        for i in range(n_blocks):
            for k in names[i % len(names) :] + names[: i % len(names)]:
                for j in range(BLOCK):
                    c0, t0 = time.thread_time(), time.perf_counter()
                    calls[k]()
                    if j:
                        wall[k].append((time.perf_counter() - t0) * 1e3)
                        cpu[k].append((time.thread_time() - c0) * 1e3)
    out = {}
    for k in calls:
        out[k], out[k + "_cpu"] = statistics.median(wall[k]), statistics.median(cpu[k])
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
        "rope ms": f"{r['ours_rope']:.2f}",
        "rope cpu ms": f"{r['ours_rope_cpu']:.2f}",
        "transformer cpu ms": f"{r['transformer_cpu']:.2f}",
        "rope transformer cpu ms": f"{r['transformer_rope_cpu']:.2f}",
        "rest ms": f"{r['rest']:.2f}",
        "outside enc": f"{r['rest_cpu'] / r['ours_cpu']:.0%}",
    }
    if "ours_bf16" in r:
        out |= {
            "bf16 ms": f"{r['ours_bf16']:.2f}",
            "bf16 Hz": f"{1e3 / r['ours_bf16']:.0f}",
            "x fp32 cpu": f"{r['ours_cpu'] / r['ours_bf16_cpu']:.2f}",
            "bf16 x naive cpu": f"{r['naive_bf16_cpu'] / r['ours_bf16_cpu']:.2f}",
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
    ap.add_argument("--no-bf16", action="store_true", help="skip the bfloat16 copy's paths")
    args = ap.parse_args(argv)
    default_threads = torch.get_num_threads()
    print(f"machine: {machine()}; {load()}")
    window = args.window_encoders.split(",")

    def measure(th: int, e: str, t: int, b: int) -> dict:
        torch.set_num_threads(th or default_threads)
        r = bench(e, b, t, args.seconds, e in window, not args.no_bf16)
        return row(e, b, t, torch.get_num_threads(), r)

    points = [
        (th, e, t, b)
        for th in map(int, args.threads.split(","))
        for e in args.encoders.split(",")
        for t in map(int, args.contexts.split(","))
        for b in map(int, args.batches.split(","))
    ]
    return run_grid(measure, points)


if __name__ == "__main__":
    main()

"""Demonstration collection: expert attempts rendered as they run against rendered once kept.

    python -m benchmarks.bench_collect [--episodes 20] [--dart 0.04] [--image-size 96]

Both rows run the same expert attempts (episode seeds of the pick-and-place suite, DART noise, 10
post-success steps, the main job's settings) in this process, alternating per episode so that a
change of machine load hits both alike. "live" renders both cameras at every step (what collection
did until 2026-12-21); "deferred" runs the physics alone, keeps a snapshot of the arrays a render
reads per frame and draws the frames only of an attempt the expert solved. A failed attempt (the
collector retries it with a new layout) then costs its physics only. The two give the same pixels
(checked here per episode, and in tests/data/test_collect.py).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import load, machine, table
from otter_exp.data.expert_rollout import episode_seed, rollout_expert
from otter_exp.envs.episode import TabletopTaskEnv


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=20, help="expert attempts per row")
    ap.add_argument("--dart", type=float, default=0.04, help="DART noise scale (m), as data=pnp")
    ap.add_argument("--image-size", type=int, default=96)
    ap.add_argument("--suite", default="pnp_train")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}; {load()}")
    env = TabletopTaskEnv(args.suite, image_size=args.image_size, max_steps=120)
    secs = {"live": 0.0, "deferred": 0.0}
    steps, kept, failed_steps = 0, 0, 0
    try:
        rollout_expert(env, 0, 0, post_success_steps=10)  # warm the renderer
        for i in range(args.episodes):
            seed = episode_seed(0, args.suite, i, 0)
            out = {}
            for row in secs:
                t0 = time.perf_counter()
                out[row] = rollout_expert(env, i % len(env.suite), seed, post_success_steps=10,
                                          dart_noise=args.dart, defer_render=row == "deferred")
                secs[row] += time.perf_counter() - t0
            a, b = out["live"], out["deferred"]
            n = len(a.episode["proprio"])
            steps += n
            if a.success != b.success or (a.success and any(
                    not np.array_equal(a.episode["pixels"][c], b.episode["pixels"][c]) for c in env.cameras)):
                raise AssertionError(f"episode {i}: deferred rendering differs from live rendering")
            kept += a.success
            failed_steps += 0 if a.success else n
    finally:
        env.close()
    rows = [{"row": row, "seconds": f"{s:.1f}", "attempts/s": f"{args.episodes / s:.2f}",
             "steps/s": f"{steps / s:.0f}"} for row, s in secs.items()]
    print(table(rows, ["row", "seconds", "attempts/s", "steps/s"]))
    print(f"{args.episodes} attempts, {kept} kept; {steps} steps, {failed_steps} of them in failed attempts "
          f"({failed_steps / max(steps, 1):.0%}); pixels equal in every kept attempt")
    ratio = secs["live"] / secs["deferred"]
    print(f"deferred rendering: {ratio:.2f}x live; {load()}")
    return {"ratio": ratio, "kept": kept, "steps": steps, "failed_steps": failed_steps}


if __name__ == "__main__":
    main()

"""Measure the scripted experts' success per suite: ``python -m otter_exp.envs.check_experts``.

Runs ``--episodes`` episodes per suite (task i % len(suite), layout seed i), without rendering,
and prints success, mean score, mean length and the failure reasons. Exits non-zero when a suite
falls below ``--min-success``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

import numpy as np

from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.envs.tasks import list_suites


def run_suite(suite: str, episodes: int, max_steps: int, seed0: int = 0) -> dict:
    env = TabletopTaskEnv(suite, max_steps=max_steps, render=False)
    scores, successes, lengths, reasons, failed = [], [], [], Counter(), []
    for i in range(episodes):
        env.reset(task_index=i % len(env.suite), episode_seed=seed0 + i)
        while True:
            action, _ = env.expert_action()
            r = env.step(action)
            if r.terminated or r.truncated:
                break
        scores.append(r.score)
        successes.append(r.success)
        lengths.append(env.steps)
        if not r.success:
            reasons[f"{env.task.name}: {r.reason or 'time limit'}"] += 1
            failed.append(seed0 + i)
    env.close()
    return {
        "suite": suite,
        "episodes": episodes,
        "success": float(np.mean(successes)),
        "score": float(np.mean(scores)),
        "mean_len": float(np.mean(lengths)),
        "max_len": int(np.max(lengths)),
        "failures": reasons,
        "failed_seeds": failed,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suites", nargs="*", default=[s for s in list_suites() if s != "pretrain_mix"])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--max-steps", type=int, default=120)
    p.add_argument("--seed0", type=int, default=0)
    p.add_argument("--min-success", type=float, default=0.95)
    a = p.parse_args(argv)
    ok = True
    print(f"{'suite':<15} {'episodes':>8} {'success':>8} {'score':>6} {'len':>6} {'max':>4} {'sec':>6}")
    for suite in a.suites:
        t = time.perf_counter()
        r = run_suite(suite, a.episodes, a.max_steps, a.seed0)
        dt = time.perf_counter() - t
        print(
            f"{suite:<15} {r['episodes']:>8} {r['success']:>8.3f} {r['score']:>6.3f} {r['mean_len']:>6.1f} "
            f"{r['max_len']:>4} {dt:>6.1f}",
            flush=True,
        )
        for reason, n in r["failures"].most_common(5):
            print(f"    {n:>3} x {reason}")
        if r["failed_seeds"]:
            print(f"    failed episode seeds: {r['failed_seeds'][:20]}")
        ok &= r["success"] >= a.min_success
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Rollout throughput: batched evaluation with the policy acting, against raw physics + render.

    python -m benchmarks.bench_rollout [--envs 1,8] [--steps 40] [--encoder emb_small] [--threads 1]

Raw: the same number of plain ``TabletopTaskEnv`` episode loops (physics, both cameras rendered, no
TorchRL, no policy) stepped with a hold-still action. Ours: the evaluator's path, a TorchRL SerialEnv of
the same envs rolled out with ``env.rollout`` and the policy's ``select_action`` (text encoded once per
episode, each frame once, incremental transformer). Both report env-steps/s summed over the envs, and
the ratio of the two (the target: >= 70% at 8 envs), and the share of the evaluation's wall time spent
inside the policy's ``select_action``. The encoder runs with random weights by default
(``--pretrained none``): speed does not depend on the weights. Peak RSS of the process is printed at
the end.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from tensordict import TensorDict

from benchmarks.common import compose, load, machine, peak_rss_mb, table
from otter_exp.envs import make_batched_env
from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.evaluation.rollout import SEED_KEY, TASK_KEY, PolicyActor
from otter_exp.models.build import build_policy
from otter_exp.models.encoders import build_encoder

HOLD = np.array([0, 0, 0, 1, 0, 0, 0, 1, 0, 0.0], dtype=np.float32)  # no motion, gripper open


def raw_rate(suite: str, n: int, steps: int, image_size: int, cameras) -> float:
    envs = [
        TabletopTaskEnv(suite, seed=i, image_size=image_size, cameras=cameras, max_steps=10**6)
        for i in range(n)
    ]
    for i, e in enumerate(envs):
        e.reset(task_index=i % len(e.suite), episode_seed=i)
    t0 = time.perf_counter()
    for _ in range(steps):
        for e in envs:
            e.step(HOLD)
    return n * steps / (time.perf_counter() - t0)


class TimedActor:
    """Wraps the evaluator's actor and adds up the wall time spent in it (the policy's share)."""

    def __init__(self, actor):
        self.actor, self.seconds = actor, 0.0

    def __call__(self, td):
        t0 = time.perf_counter()
        out = self.actor(td)
        self.seconds += time.perf_counter() - t0
        return out


def policy_rate(cfg, suite: str, n: int, steps: int) -> tuple[float, float]:
    """-> (env-steps/s of the evaluation with the policy acting, share of its time in the policy)."""
    enc = build_encoder(cfg.encoder, cfg.ablation).eval()
    policy = build_policy(cfg, encoder=enc).eval()
    cams = sorted(cfg.data.cameras)
    env = make_batched_env(
        suite, n, image_size=int(cfg.encoder.image_size), cameras=tuple(cams), max_steps=10**6
    )
    reset = TensorDict({TASK_KEY: torch.arange(n) % 10, SEED_KEY: torch.arange(n)}, batch_size=[n])
    td = env.reset(reset)
    policy.reset([str(s) for s in td.get("instruction").tolist()])
    actor = TimedActor(PolicyActor(policy, cams, torch.device("cpu")))
    with torch.inference_mode():
        t0 = time.perf_counter()
        env.rollout(steps, actor, auto_reset=False, tensordict=td, break_when_any_done=False)
        dt = time.perf_counter() - t0
    env.close()
    return n * steps / dt, actor.seconds / dt


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="1,8")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--encoder", default="emb_small")
    ap.add_argument("--suite", default="pnp_train")
    ap.add_argument("--pretrained", default="none", help="encoder.pretrained (none: random weights)")
    ap.add_argument("--context", type=int, default=0, help="policy.context (0: the config's)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    over = [f"encoder={args.encoder}", f"encoder.pretrained={args.pretrained}"]
    cfg = compose(over + ([f"policy.context={args.context}"] if args.context else []))
    print(f"machine: {machine()}; {load()}; T={cfg.policy.context}")
    rows = []
    for n in map(int, args.envs.split(",")):
        raw = raw_rate(
            args.suite, n, args.steps, int(cfg.encoder.image_size), tuple(sorted(cfg.data.cameras))
        )
        ours, share = policy_rate(cfg, args.suite, n, args.steps)
        rows.append(
            {
                "envs": n,
                "raw physics+render steps/s": f"{raw:.1f}",
                "eval with policy steps/s": f"{ours:.1f}",
                "ratio": f"{ours / raw:.0%}",
                "time in policy": f"{share:.0%}",
            }
        )
        print(table(rows[-1:], list(rows[-1])), flush=True)
    print(f"\nall rows ({load()}):")
    print(table(rows, list(rows[0])))
    print(f"peak RSS {peak_rss_mb():.0f} MB")
    return {"rows": rows}


if __name__ == "__main__":
    main()

"""Rollout throughput: batched evaluation with the policy acting, against raw physics + render.

    python -m benchmarks.bench_rollout [--envs 1,8] [--steps 40] [--encoder emb_small] [--threads 1]
        [--groups 1,2] [--precision bf16] [--overlap]

Raw: the same number of plain ``TabletopTaskEnv`` episode loops (physics, both cameras rendered, no
TorchRL, no policy) stepped with a hold-still action, once before and once after the policy loops
(the ratios use their mean, as the machine's load drifts between loops). Ours: the evaluator's own
path (``evaluator.EnvGroups`` + ``rollout.run_wave``: TorchRL SerialEnvs rolled out with
``env.rollout`` and the policy's ``step``), for each ``eval.groups`` value asked for: with 1
group the envs and the policy take turns in this thread; with 2 each half of the envs is created,
stepped and rendered by its own worker thread while the policy acts for the other half (MuJoCo and
torch release the GIL; each group keeps its own closed-loop state, and with no lock the policy may
step for both groups at once). Each reports env-steps/s summed over the envs, its ratio to raw (the
target: >= 70% at 8 envs), and the time spent inside the policy's ``step`` over the wall time (summed
over the groups' threads: with 2 groups it can pass 100%).

With ``--overlap`` two more loops run on the same envs, without TorchRL (the reference the evaluator's
groups were modelled on): "plain", the policy and the envs in turn in one thread, and "overlap", two
halves in worker threads, as above.

The encoder runs with random weights by default (``--pretrained none``): speed does not depend on the
weights. Peak RSS of the process is printed at the end.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

from benchmarks.common import load, machine, peak_rss_mb, table
from otter_exp.config import compose
from otter_exp.envs import make_batched_env
from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.evaluation.evaluator import EnvGroups
from otter_exp.evaluation.rollout import EpisodeSpec
from otter_exp.factories import make_policy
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


class TimedPolicy:
    """The policy, adding up the wall time spent in ``step`` (the policy's share)."""

    def __init__(self, policy):
        self.policy, self.seconds = policy, 0.0

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def step(self, obs, state):
        t0 = time.perf_counter()
        out = self.policy.step(obs, state)
        self.seconds += time.perf_counter() - t0
        return out


def _policy(cfg):
    """The config's policy in eval mode, in bf16 when ``precision=bf16`` (as the evaluator does)."""
    enc = build_encoder(cfg.encoder, cfg.ablation).eval()
    policy = make_policy(cfg, enc).eval()
    return policy.set_inference_dtype(cfg.precision) if cfg.precision != "fp32" else policy


def policy_rate(cfg, suite: str, n: int, steps: int, groups: int) -> tuple[float, float]:
    """-> (env-steps/s of the evaluator's path with the policy acting, share of its wall time spent in
    the policy). The evaluator's own ``EnvGroups`` and ``run_wave``: ``groups`` batched envs (each in
    its own thread when > 1), reset to n episodes that cannot end within ``steps``; the rate counts
    from the end of the reset to the last step (``run_wave``'s per-episode wall time)."""
    policy = TimedPolicy(_policy(cfg))
    cams = sorted(cfg.data.cameras)
    size = int(cfg.encoder.image_size)

    def make(suite: str, k: int):
        return make_batched_env(suite, k, image_size=size, cameras=tuple(cams), max_steps=10**6)

    envs = EnvGroups(make, suite, n, groups, policy)
    try:
        specs = [EpisodeSpec("bench", suite, i % 10, 0, i) for i in range(n)]
        with torch.inference_mode():
            rows, _ = envs.run_wave(specs, cameras=cams, max_steps=steps, device=torch.device("cpu"))
    finally:
        envs.close()
    if any(r["length"] != steps for r in rows):
        raise RuntimeError("an episode ended early: the rate would count fewer steps")
    dt = max(r["wall_s"] for r in rows)
    return n * steps / dt, policy.seconds / dt


def _make_envs(suite: str, first: int, n: int, image_size: int, cameras) -> tuple[list, list[dict]]:
    envs = [
        TabletopTaskEnv(suite, seed=i, image_size=image_size, cameras=cameras, max_steps=10**6)
        for i in range(first, first + n)
    ]
    obs = [e.reset(task_index=i % len(e.suite), episode_seed=i) for i, e in enumerate(envs, first)]
    return envs, obs


def _step_envs(envs: list, actions) -> list[dict]:
    return [e.step(a).obs for e, a in zip(envs, actions)]


def _close_envs(envs: list) -> None:
    for e in envs:
        e.close()


def _batch_obs(obs: list[dict], cams) -> dict:
    out = {("pixels", c): torch.from_numpy(np.stack([o["pixels"][c] for o in obs])) for c in cams}
    out["proprio"] = torch.from_numpy(np.stack([o["proprio"] for o in obs])).float()
    return out


def split_rate(cfg, suite: str, n: int, steps: int, halves: bool) -> tuple[float, float]:
    """-> (env-steps/s, share of wall time in the policy) of the loop without TorchRL: envs and policy
    in turn in this thread (halves=False), or two halves of the envs, each in its own worker thread,
    stepping while the policy acts for the other half (halves=True)."""
    policy = _policy(cfg)
    cams, size = tuple(sorted(cfg.data.cameras)), int(cfg.encoder.image_size)
    sizes = [n // 2, n - n // 2] if halves and n > 1 else [n]
    pools = [ThreadPoolExecutor(max_workers=1) for _ in sizes] if halves else [None] * len(sizes)
    starts = [sum(sizes[:g]) for g in range(len(sizes))]
    made = [
        pool.submit(_make_envs, suite, first, k, size, cams) if pool else None
        for pool, first, k in zip(pools, starts, sizes)
    ]
    groups, states, pending = [], [], []
    for g, (pool, first, k) in enumerate(zip(pools, starts, sizes)):
        envs, obs = made[g].result() if pool else _make_envs(suite, first, k, size, cams)
        groups.append(envs)
        states.append(policy.init_state([o["instruction"] for o in obs]))
        pending.append(obs)
    in_policy = 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        for g, envs in enumerate(groups):
            obs = pending[g] if isinstance(pending[g], list) else pending[g].result()
            t1 = time.perf_counter()
            actions, states[g] = policy.step(_batch_obs(obs, cams), states[g])
            actions = actions.numpy()
            in_policy += time.perf_counter() - t1
            pending[g] = pools[g].submit(_step_envs, envs, actions) if pools[g] else _step_envs(envs, actions)
    for p in pending:
        if not isinstance(p, list):
            p.result()
    dt = time.perf_counter() - t0
    for pool, envs in zip(pools, groups):  # GL contexts are closed by the thread that made them
        if pool:
            pool.submit(_close_envs, envs).result()
            pool.shutdown()
        else:
            _close_envs(envs)
    return n * steps / dt, in_policy / dt


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="1,8")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--encoder", default="emb_small")
    ap.add_argument("--suite", default="pnp_train")
    ap.add_argument("--pretrained", default="none", help="encoder.pretrained (none: random weights)")
    ap.add_argument("--context", type=int, default=0, help="policy.context (0: the config's)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--overlap", action="store_true", help="also the plain and the overlapped loops")
    ap.add_argument("--precision", default="fp32", help="fp32 | bf16 (encoder and transformer in bf16)")
    ap.add_argument("--groups", default="1,2", help="eval.groups values to run the evaluator's path with")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    over = [f"encoder={args.encoder}", f"encoder.pretrained={args.pretrained}", f"precision={args.precision}"]
    cfg = compose(over + ([f"policy.context={args.context}"] if args.context else []), check=True)
    print(f"machine: {machine()}; {load()}; T={cfg.policy.context}; {cfg.precision}")
    rows = []
    for n in map(int, args.envs.split(",")):
        size, cams = int(cfg.encoder.image_size), tuple(sorted(cfg.data.cameras))
        raw_before = raw_rate(args.suite, n, args.steps, size, cams)
        ours = {g: policy_rate(cfg, args.suite, n, args.steps, g) for g in map(int, args.groups.split(","))}
        if args.overlap:
            plain, plain_share = split_rate(cfg, args.suite, n, args.steps, halves=False)
            over, over_share = split_rate(cfg, args.suite, n, args.steps, halves=True)
        raw_after = raw_rate(args.suite, n, args.steps, size, cams)
        raw = (raw_before + raw_after) / 2  # the load drifts: the mean of one raw run before, one after
        row = {
            "envs": n,
            "raw before/after": f"{raw_before:.1f}/{raw_after:.1f}",
            "raw physics+render steps/s": f"{raw:.1f}",
        }
        for g, (rate, share) in ours.items():
            row |= {f"eval groups={g} steps/s": f"{rate:.1f}", f"ratio g={g}": f"{rate / raw:.0%}",
                    f"in policy g={g}": f"{share:.0%}"}
        if args.overlap:
            row.update(
                {
                    "plain steps/s": f"{plain:.1f}",
                    "plain ratio": f"{plain / raw:.0%}",
                    "overlap steps/s": f"{over:.1f}",
                    "overlap ratio": f"{over / raw:.0%}",
                    "overlap in policy": f"{over_share:.0%}",
                }
            )
        rows.append(row)
        print(table(rows[-1:], list(rows[-1])), flush=True)
    print(f"\nall rows ({load()}):")
    print(table(rows, list(rows[0])))
    print(f"peak RSS {peak_rss_mb():.0f} MB")
    return {"rows": rows}


if __name__ == "__main__":
    main()

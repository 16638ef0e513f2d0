"""Evaluation throughput: ways of running the policy on 8 envs, side by side, against raw physics + render.

    python -m benchmarks.bench_rollout [--envs 8] [--steps 40] [--rounds 3] [--encoder emb_tiny]
        [--variants pool,serial,parallel] [--threads 1] [--precision fp32]

Every variant runs the evaluator's own wave (``rollout.run_wave``: ``env.rollout`` with the stateless
TensorDict module ``models.actor.ClosedLoopActor``) on the same n episodes (layouts that cannot end
within ``--steps``), timed from the end of its reset to its last step, on n envs of one kind:

- ``pool``: TorchRL's threaded env pool (``AsyncEnvPool(backend="threading")``) of n single envs, as
  the evaluator builds it (``envpool.make_env_pool``): its threads step the envs at once.
- ``serial``: one SerialEnv (the envs step in turn, in this thread).
- ``parallel``: TorchRL's ``ParallelEnv`` (one worker process per env, spawned).
- ``pool_unlocked``: the pool with ``envs.scene.GL_LOCK`` swapped for a no-op while it runs, i.e. the
  threads rendering at once as before 2026-12-21: what the lock that keeps Mesa's software renderer
  from segfaulting costs.

The evaluator's former env groups (2 SerialEnvs stepped by their own threads while the policy acted
for the other) measured 92% of raw against the pool's 107% with emb_tiny (docs/performance.md) and
were removed with it.

Raw: the same number of plain ``TabletopTaskEnv`` episode loops (physics, both cameras rendered, no
TorchRL, no policy) stepped with a hold-still action. The machine's cores are shared with other
jobs: the variants (raw included) are interleaved in ``--rounds`` rounds on envs made once, and each
reports its best round; the load average is printed with them. Episodes/s counts episodes of
``--steps`` steps (env-steps/s = episodes/s x steps); the ratio is to raw's best round.

The encoder runs with random weights by default (``--pretrained none``): speed does not depend on the
weights. Peak RSS of the process is printed at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np
import torch

from benchmarks.common import load, machine, peak_rss_mb, table
from otter_exp.config import compose
from otter_exp.envpool import make_env_pool
from otter_exp.envs import make_batched_env, scene
from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.evaluation.rollout import EpisodeSpec, run_wave
from otter_exp.factories import make_policy
from otter_exp.models.encoders import build_encoder

HOLD = np.array([0, 0, 0, 1, 0, 0, 0, 1, 0, 0.0], dtype=np.float32)  # no motion, gripper open


class Raw:
    """n plain episode loops: physics and both cameras rendered, no TorchRL, no policy."""

    def __init__(self, cfg, suite: str, n: int):
        size, cams = int(cfg.encoder.image_size), tuple(sorted(cfg.data.cameras))
        self.envs = [TabletopTaskEnv(suite, seed=i, image_size=size, cameras=cams, max_steps=10**6)
                     for i in range(n)]

    def run(self, steps: int) -> float:
        for i, e in enumerate(self.envs):
            e.reset(task_index=i % len(e.suite), episode_seed=i)
        t0 = time.perf_counter()
        for _ in range(steps):
            for e in self.envs:
                e.step(HOLD)
        return time.perf_counter() - t0

    def close(self) -> None:
        _close_envs(self.envs)


def _policy(cfg):
    """The config's policy in eval mode, in bf16 when ``precision=bf16`` (as the evaluator does)."""
    enc = build_encoder(cfg.encoder, cfg.ablation).eval()
    policy = make_policy(cfg, enc).eval()
    return policy.set_inference_dtype(cfg.precision) if cfg.precision != "fp32" else policy


def _specs(suite: str, n: int) -> list[EpisodeSpec]:
    return [EpisodeSpec("bench", suite, i % 10, 0, i) for i in range(n)]


class Wave:
    """The evaluator's wave (``rollout.run_wave``: ``env.rollout`` with the stateless
    ``ClosedLoopActor``) on n envs of one kind: TorchRL's threaded pool (the evaluator's,
    ``envpool.make_env_pool``), one SerialEnv, or a ParallelEnv."""

    def __init__(self, cfg, suite: str, n: int, kind: str, policy):
        self.suite, self.n, self.cams, self.policy = suite, n, sorted(cfg.data.cameras), policy
        kw = dict(image_size=int(cfg.encoder.image_size), cameras=tuple(self.cams), max_steps=10**6)
        self.unlocked = kind == "pool_unlocked"
        if kind in ("pool", "pool_unlocked"):
            self.env = make_env_pool(suite, n, **kw)
        else:
            self.env = make_batched_env(suite, n, parallel=kind == "parallel", **kw)

    def run(self, steps: int) -> float:
        lock = scene.GL_LOCK
        if self.unlocked:
            scene.GL_LOCK = contextlib.nullcontext()
        try:
            return self._run(steps)
        finally:
            scene.GL_LOCK = lock

    def _run(self, steps: int) -> float:
        with torch.inference_mode():
            rows, _ = run_wave(self.env, self.policy, _specs(self.suite, self.n), cameras=self.cams,
                               max_steps=steps)
        if any(r["length"] != steps for r in rows):
            raise RuntimeError("an episode ended early: the rate would count fewer steps")
        return max(r["wall_s"] for r in rows)  # from the end of the reset to the last step

    def close(self) -> None:
        self.env.close()


VARIANTS = ("pool", "serial", "parallel", "pool_unlocked")


def compare(cfg, suite: str, n: int, steps: int, rounds: int, names: list[str]) -> list[dict]:
    """Raw and every variant on envs made once, interleaved in ``rounds`` rounds -> a row per variant
    with its best round (the seconds of every round listed)."""
    policy = _policy(cfg)
    made = {"raw": Raw(cfg, suite, n)}
    try:
        for name in names:
            t0 = time.perf_counter()
            if name not in VARIANTS:
                raise ValueError(f"unknown variant {name!r}; known: {', '.join(VARIANTS)}")
            made[name] = Wave(cfg, suite, n, name, policy)
            print(f"{name}: made in {time.perf_counter() - t0:.1f} s", flush=True)
        for v in made.values():
            v.run(2)  # warm-up: renderers made, pages in, threads and workers started
        seconds = {name: [] for name in made}
        for r in range(rounds):
            for name, v in made.items():
                seconds[name].append(v.run(steps))
            print(f"round {r + 1}/{rounds}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in seconds.items())
                  + f"; {load()}", flush=True)
    finally:
        for v in made.values():
            v.close()
    raw = n / min(seconds["raw"])  # episodes/s
    rows = []
    for name, secs in seconds.items():
        eps = n / min(secs)
        rows.append({"variant": name, "episodes/s": f"{eps:.3f}", "env-steps/s": f"{eps * steps:.1f}",
                     "ratio to raw": f"{eps / raw:.0%}", "rounds s": " ".join(f"{s:.2f}" for s in secs)})
    return rows


def _close_envs(envs: list) -> None:
    for e in envs:
        e.close()


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--encoder", default="emb_tiny")
    ap.add_argument("--suite", default="pnp_train")
    ap.add_argument("--pretrained", default="none", help="encoder.pretrained (none: random weights)")
    ap.add_argument("--context", type=int, default=0, help="policy.context (0: the config's)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"some of {', '.join(VARIANTS)}")
    ap.add_argument("--precision", default="fp32", help="fp32 | bf16 (encoder and transformer in bf16)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    over = [f"encoder={args.encoder}", f"encoder.pretrained={args.pretrained}", f"precision={args.precision}"]
    cfg = compose(over + ([f"policy.context={args.context}"] if args.context else []), check=True)
    print(f"machine: {machine()}; {load()}; T={cfg.policy.context}; {cfg.precision}")
    n = args.envs
    rows = compare(cfg, args.suite, n, args.steps, args.rounds, args.variants.split(","))
    print(f"\n{n} envs x {args.steps} steps, best of {args.rounds} rounds ({load()}):")
    print(table(rows, list(rows[0])))
    print(f"peak RSS {peak_rss_mb():.0f} MB")
    return {"rows": rows}


if __name__ == "__main__":
    main()

"""Environment throughput, every layer side by side in one run, as ratios to raw physics.

    python -m benchmarks.bench_env [--steps 200] [--image-size 96] [--suite pnp_train]

Rows (control steps of 0.1 s; a batched row counts frames, i.e. steps x envs):
raw physics (substeps only), physics + rendering both cameras, the TorchRL env, SerialEnv and
ParallelEnv of 2, and a Collector over the default batched env. The policy holds the gripper
still (zero delta), so every row simulates the same scene and no episode ends mid-measure.

On a loaded 2-core machine torch's intra-op threads fight Mesa's render threads: stacking and
cloning the batched tensordicts then costs more than rendering. ``--torch-threads 1`` shows it.
"""

from __future__ import annotations

import argparse
import time

import torch

from benchmarks.common import machine, table
from otter_exp.envs import make_batched_env, make_env
from otter_exp.envs.episode import TabletopTaskEnv

HOLD = torch.tensor([0, 0, 0, 1, 0, 0, 0, 1, 0, 0], dtype=torch.float32)


def hold_policy(td):
    td.set("action", HOLD.expand(*td.batch_size, 10).clone())
    return td


def _rate(fn, frames: int) -> float:
    t0 = time.perf_counter()
    fn()
    return frames / (time.perf_counter() - t0)


def bench_core(suite: str, steps: int, size: int, render: bool) -> float:
    core = TabletopTaskEnv(suite, image_size=size, max_steps=10**9)
    core.reset(task_index=0, episode_seed=0)
    scene = core.scene
    pos, rot = scene.gripper_pos(), scene.gripper_rot()

    def run(n: int) -> None:
        for _ in range(n):
            scene.set_gripper_target(pos, rot, 0.0)
            scene.step(core.substeps)
            if render:
                for cam in core.cameras:
                    scene.render(cam)

    run(10)  # warm the renderer
    rate = _rate(lambda: run(steps), steps)
    core.close()
    return rate


def bench_torchrl(suite: str, steps: int, size: int) -> float:
    env = make_env(suite, image_size=size, max_steps=10**9)
    env.rollout(10, hold_policy, break_when_any_done=False)
    rate = _rate(lambda: env.rollout(steps, hold_policy, break_when_any_done=False), steps)
    env.close()
    return rate


def bench_batched(suite: str, steps: int, size: int, parallel: bool) -> float:
    env = make_batched_env(suite, 2, parallel=parallel, image_size=size, max_steps=10**9)
    env.rollout(5, hold_policy, break_when_any_done=False)
    rate = _rate(lambda: env.rollout(steps // 2, hold_policy, break_when_any_done=False), 2 * (steps // 2))
    env.close()
    return rate


def bench_collector(suite: str, steps: int, size: int) -> float:
    from torchrl.collectors import Collector

    env = make_batched_env(suite, 2, image_size=size, max_steps=10**9)
    frames = 2 * (steps // 2)
    col = Collector(env, hold_policy, frames_per_batch=frames // 4, total_frames=frames + frames // 4)
    it = iter(col)
    next(it)  # warm-up batch
    t0 = time.perf_counter()
    n = sum(b.numel() for b in it)
    rate = n / (time.perf_counter() - t0)
    col.shutdown()
    return rate


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--image-size", type=int, default=96)
    p.add_argument("--suite", default="pnp_train")
    p.add_argument("--torch-threads", type=int, default=0, help="set torch threads first (0: leave as is)")
    a = p.parse_args(argv)
    if a.torch_threads:
        torch.set_num_threads(a.torch_threads)
    print(f"machine: {machine()}; suite {a.suite}; {a.image_size} px, 2 cameras; {a.steps} steps per row")
    rows = []
    raw = bench_core(a.suite, a.steps, a.image_size, render=False)
    measures = [
        ("raw physics", raw),
        ("physics + render", bench_core(a.suite, a.steps, a.image_size, render=True)),
        ("TorchRL env", bench_torchrl(a.suite, a.steps, a.image_size)),
        ("SerialEnv x2", bench_batched(a.suite, a.steps, a.image_size, parallel=False)),
        ("ParallelEnv x2", bench_batched(a.suite, a.steps, a.image_size, parallel=True)),
        ("Collector(SerialEnv x2)", bench_collector(a.suite, a.steps, a.image_size)),
    ]
    for name, rate in measures:
        rows.append(
            {
                "layer": name,
                "steps/s": f"{rate:.1f}",
                "ms/step": f"{1e3 / rate:.2f}",
                "ratio to raw": f"{rate / raw:.3f}",
            }
        )
    print(table(rows, ["layer", "steps/s", "ms/step", "ratio to raw"]))
    ser = float(rows[3]["steps/s"])
    par = float(rows[4]["steps/s"])
    print(
        f"ParallelEnv / SerialEnv = {par / ser:.2f}  (default: {'parallel' if par > 1.1 * ser else 'serial'})"
    )


if __name__ == "__main__":
    main()

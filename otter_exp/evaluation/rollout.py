"""Batched closed-loop rollouts of a policy through a TorchRL batched env.

Episodes run in waves of ``num_envs``: each wave resets every sub-env to a chosen (task, layout seed),
then ``env.rollout(..., break_when_all_done=True)`` steps them together with the policy's stateless
TensorDict module (``models.actor.ClosedLoopActor``: the closed-loop state travels in the tensordict,
started from the wave's instructions, text encoded once per episode), and TorchRL's partial steps stop
stepping (and rendering) the sub-envs whose episode ended. The policy acts through ``step`` on the
whole batch, so its temporal ensembling and receding horizon are the ones used in deployment. Each
row records why its episode ended (``end_reason``, the world's ``scoring.END_REASONS``), the first step
the target was lifted (``lift_step``, -1: never) and the first grasp's xy distance to the target
(``grasp_xy``, metres; NaN: the gripper never closed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict

from otter_exp.models.actor import STATE_KEY, ClosedLoopActor

# Reset keys the world reads to choose each sub-env's episode (see otter_exp.envs).
TASK_KEY, SEED_KEY = "reset_task_index", "reset_episode_seed"


@dataclass(frozen=True)
class EpisodeSpec:
    split: str
    suite: str
    task_index: int
    episode: int  # k-th evaluation episode of this task
    seed: int  # layout seed
    video: bool = False


def _strings(x) -> list[str]:
    """A NonTensorStack (or list) of strings -> list[str]."""
    x = x.tolist() if hasattr(x, "tolist") else x
    return [str(s) for s in x]


def _first_done(done: torch.Tensor) -> torch.Tensor:
    """done (B, T) bool -> index of the first True per row, T - 1 where there is none."""
    t = done.shape[1]
    steps = torch.arange(t)[None, :].expand_as(done)
    idx = torch.where(done, steps, torch.full_like(steps, t))
    return idx.min(1).values.clamp(max=t - 1)


def _end_reason(code: int) -> str:
    """The world's integer end reason (an index into its END_REASONS) as the word."""
    from otter_exp.envs.scoring import END_REASONS

    return END_REASONS[code] if 0 <= code < len(END_REASONS) else ""


def run_wave(
    env, policy, specs: list[EpisodeSpec], *, cameras: list[str], max_steps: int
) -> tuple[list[dict], dict[int, dict[str, np.ndarray]]]:
    """One wave: len(specs) == env.batch_size[0]. Returns episode rows and videos {row: {cam: frames}}."""
    b = env.batch_size[0]
    if len(specs) != b:
        raise ValueError(f"a wave needs {b} episode specs, got {len(specs)}")
    reset = TensorDict(
        {
            TASK_KEY: torch.tensor([s.task_index for s in specs]),
            SEED_KEY: torch.tensor([s.seed for s in specs]),
        },
        batch_size=[b],
    )
    td = env.reset(reset)
    instructions = _strings(td.get("instruction")) if "instruction" in td.keys() else None
    tasks = _strings(td.get("task")) if "task" in td.keys() else [str(s.task_index) for s in specs]
    # the text is encoded here, once; without instructions (a world that gives none) it comes from
    # each observation
    td.set(STATE_KEY, policy.init_state(instructions) if instructions else policy.init_state(batch=b))
    actor = ClosedLoopActor(policy, cameras)
    stamps: list[float] = []
    t0 = time.perf_counter()
    traj = env.rollout(
        max_steps,
        actor,
        auto_reset=False,
        tensordict=td,
        break_when_all_done=True,
        break_when_any_done=False,
        callback=lambda *_: stamps.append(time.perf_counter()),
    )  # (B, T)
    t_end = time.perf_counter()
    done = traj["next", "done"].reshape(b, -1)  # (B, T)
    last = _first_done(done)  # (B,)
    score = traj["next", "score"].reshape(b, -1).float() if ("next", "score") in traj.keys(True) else None
    success = traj["next", "success"].reshape(b, -1).bool()
    keys = traj.keys(True)
    # Why each episode ended, when the world reports it (test envs may not): (B, T) per key.
    reason = traj["next", "end_reason"].reshape(b, -1) if ("next", "end_reason") in keys else None
    lift = traj["next", "lift_step"].reshape(b, -1) if ("next", "lift_step") in keys else None
    grasp = traj["next", "grasp_xy"].reshape(b, -1).float() if ("next", "grasp_xy") in keys else None
    rows, videos = [], {}
    for i, s in enumerate(specs):
        n = int(last[i]) + 1
        wall = (stamps[n - 1] if n - 1 < len(stamps) else t_end) - t0
        row = {
            "split": s.split,
            "suite": s.suite,
            "task": tasks[i],
            "task_index": s.task_index,
            "episode": s.episode,
            "seed": s.seed,
            "instruction": instructions[i] if instructions is not None else "",
            "score": float(score[i, n - 1]) if score is not None else float(success[i, n - 1]),
            "success": bool(success[i, n - 1]),
            "length": n,
            "wall_s": round(wall, 4),
            "end_reason": _end_reason(int(reason[i, n - 1])) if reason is not None else "",
            "lifted": bool(lift is not None and int(lift[i, n - 1]) >= 0),
            "lift_step": int(lift[i, n - 1]) if lift is not None else -1,
            "grasp_xy": round(float(grasp[i, n - 1]), 5) if grasp is not None else float("nan"),
        }
        rows.append(row)
        if s.video:
            videos[i] = {cam: traj["pixels", cam][i, :n].cpu().numpy() for cam in cameras}
    return rows, videos

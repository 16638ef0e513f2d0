"""Batched closed-loop rollouts of a policy through a TorchRL batched env.

Episodes run in waves of ``num_envs``: each wave resets every sub-env to a chosen (task, layout seed),
then ``env.rollout(..., break_when_all_done=True)`` steps them together, and TorchRL's partial steps
stop stepping (and rendering) the sub-envs whose episode ended. Each row records why its episode
ended (``end_reason``, the world's ``scoring.END_REASONS``), the first step the target was lifted
(``lift_step``, -1: never) and the first grasp's xy distance to the target (``grasp_xy``, metres;
NaN: the gripper never closed). The policy acts through
``step`` on the whole batch, so its temporal ensembling and receding horizon are the ones used in
deployment; each wave starts a closed-loop state from its instructions (text encoded once per
episode). With several env groups (``evaluator.evaluate(groups=...)``) each group runs its own waves
in its own thread, with its own state: the policy module holds none.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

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


class PolicyActor:
    """The policy as the callable ``env.rollout`` expects: reads the step's observation, writes "action".

    It holds this batch of environments' closed-loop state (``policy.init_state`` at the wave's
    reset, ``policy.step`` at each step); the policy module keeps none, so several actors (env
    groups in their own threads) share one policy with no lock."""

    def __init__(self, policy, cameras: list[str], device: torch.device, instructions: list[str] | None,
                 batch: int):
        self.policy, self.cameras, self.device = policy, sorted(cameras), device
        self.state = bool(getattr(policy, "oracle", False))
        # without instructions (a world that gives none) the text comes from each observation
        self.closed_loop = policy.init_state(instructions) if instructions else policy.init_state(batch=batch)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        # a plain dict with tuple keys (the policy's ``lookup`` reads both): no TensorDict per step
        obs = {"proprio": td["proprio"].to(self.device)}
        for cam in self.cameras:
            obs["pixels", cam] = td["pixels", cam].to(self.device)  # (B, H, W, 3) uint8
        if self.state:
            obs["state"] = td["state"].to(self.device)  # (B, S) privileged state (oracle_state)
        action, self.closed_loop = self.policy.step(obs, self.closed_loop)  # (B, 10)
        td["action"] = action.to(td.device if td.device is not None else "cpu", torch.float32)
        return td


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
    env, policy, specs: list[EpisodeSpec], *, cameras: list[str], max_steps: int, device: torch.device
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
    actor = PolicyActor(policy, cameras, device, instructions, b)  # the text is encoded here, once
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

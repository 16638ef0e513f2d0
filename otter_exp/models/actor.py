"""The policy's closed loop as a TensorDict module, for TorchRL's ``env.rollout`` and collectors.

``ClosedLoopActor(policy)`` reads one step of a batched env's tensordict (``"proprio"``, ``("pixels",
cam)`` per camera or ``"state"`` for oracle_state, ``"instruction"``) and writes ``"action"`` and the
policy's explicit closed-loop state under ``"policy_state"`` (``closed_loop.py``'s keys). TorchRL
carries that key to the next step's tensordict (``step_mdp`` keeps keys outside the specs), so the
state travels with the data, as a recurrent module's does, and the module holds none. A tensordict
without a state starts one from its instructions; with an ``"is_init"`` key (TorchRL's
``InitTracker`` transform, which a collector's automatic resets need) the rows that just reset start
new episodes. Each step's state is a fresh copy, so a trajectory's per-step states are what each
step saw (a few kB per env-step at the CPU scale).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from otter_exp.models.batch import as_strings

STATE_KEY = "policy_state"


class ClosedLoopActor(TensorDictModuleBase):
    """A ``TensorDictModule``-compatible actor over ``OtterPolicy.init_state`` / ``step``."""

    def __init__(self, policy, cameras: list[str] | None = None):
        super().__init__()
        self.policy = policy
        self.cameras = sorted(cameras if cameras is not None else policy.cameras)
        self.oracle = bool(getattr(policy, "oracle", False))
        frames = ["state"] if self.oracle else [("pixels", c) for c in self.cameras]
        self.in_keys = ["proprio", *frames, "instruction"]
        self.out_keys = ["action", STATE_KEY]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if td.batch_dims != 1:
            raise ValueError(f"ClosedLoopActor needs a batched env (one batch dim), got {td.batch_size}")
        instructions = as_strings(td.get("instruction")) if "instruction" in td.keys() else None
        state = td.get(STATE_KEY, None)
        if state is None:
            state = self.policy.init_state(instructions, batch=None if instructions else td.batch_size[0])
        else:
            state = state.clone()  # the trajectory keeps each step's state as it was
            init = td.get("is_init", None)
            if init is not None and bool(init.any()):
                state = self.policy.reset_state(state, init.reshape(-1), instructions)
        dev = self.policy.action_mean.device
        obs = {"proprio": td["proprio"].to(dev)}
        for key in self.in_keys[1:-1]:
            obs[key] = td[key].to(dev)
        action, state = self.policy.step(obs, state)
        td.set("action", action.to(td.device or "cpu", torch.float32))
        td.set(STATE_KEY, state)
        return td

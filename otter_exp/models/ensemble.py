"""Temporal ensembling and receding-horizon execution of action chunks, in absolute pose space.

A chunk predicted at step t holds H deltas a_i = T_ee(t)^-1 T_{t+i} (gripper absolute). Each is turned
into an absolute target once, ``absolute_target(ee_t, a_i)``, when the chunk arrives. At a later step s
the targets that chunks predicted for s are blended (positions and gripper averaged; the two rotation
rows averaged, then re-orthonormalised by Gram-Schmidt) and returned as a delta from the *current*
pose, ``delta_action(ee_s, target)``.

Execution rule, with E = exec_horizon:
- ``mode="none"`` (receding horizon): a new chunk every E steps; step s executes action s - t of the
  latest chunk predicted at t.
- ``mode="exp"`` / ``"uniform"`` (temporal ensembling): a new chunk every step; step s blends action
  s - t of each of the last E chunks (t = s-E+1..s), i.e. every chunk contributes its first E actions.
  "exp" weighs them w = exp(-k * i) with i = 0 for the oldest (ACT's convention), "uniform" equally.
"""

from __future__ import annotations

import torch

from otter_exp import geometry


def blend_targets(targets: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """targets: (B, C, 10) absolute poses; weights: (B, C), >= 0, each row summing to > 0 -> (B, 10)."""
    w = weights / weights.sum(-1, keepdim=True)  # (B, C)
    mean = (targets * w[..., None]).sum(1)  # (B, 10)
    rot = geometry.matrix_to_rot6d(geometry.rot6d_to_matrix(mean[..., 3:9]))  # (B, 6) orthonormal rows
    return torch.cat([mean[..., :3], rot, mean[..., 9:10]], dim=-1)


class TemporalEnsembler:
    """Per-environment store of recent chunks (as absolute targets) and the blending rule above."""

    def __init__(self, horizon: int, exec_horizon: int, mode: str = "exp", k: float = 0.01):
        if mode not in ("exp", "uniform", "none"):
            raise ValueError(f"ensemble={mode!r}: use exp, uniform or none")
        if not 1 <= exec_horizon <= horizon:
            raise ValueError(f"exec_horizon={exec_horizon} must lie in [1, horizon={horizon}]")
        self.horizon, self.exec_horizon, self.mode, self.k = horizon, exec_horizon, mode, k
        self.slots = 1 if mode == "none" else exec_horizon
        self.targets: torch.Tensor | None = None  # (B, S, H, 10), slot 0 newest
        self.age: torch.Tensor | None = None  # (B, S) steps since each slot's chunk was predicted
        self.valid: torch.Tensor | None = None  # (B, S)

    BUFFERS = ("targets", "age", "valid")

    def buffers(self) -> dict[str, torch.Tensor]:
        """The per-environment store, as the policy's explicit closed-loop state holds it."""
        return {"targets": self.targets, "age": self.age, "valid": self.valid}

    def bind(self, buffers=None) -> TemporalEnsembler:
        """A copy of this rule over ``buffers`` (a mapping as ``buffers()`` returns; None: none yet, for
        ``reset``). The policy keeps one rule and runs each batch of environments' store through its
        own bound copy, so that no store lives in the module; the copy replaces its buffers, never
        writes into them."""
        ens = TemporalEnsembler.__new__(TemporalEnsembler)
        ens.horizon, ens.exec_horizon, ens.mode, ens.k = self.horizon, self.exec_horizon, self.mode, self.k
        ens.slots = self.slots
        ens.targets, ens.age, ens.valid = (None if buffers is None else buffers[k] for k in self.BUFFERS)
        return ens

    def reset(self, batch: int, like: torch.Tensor, done: torch.Tensor | None = None) -> None:
        """Forget every chunk (done=None) or only those of rows where ``done`` (B,) is True."""
        if done is None or self.targets is None or self.targets.shape[0] != batch:
            self.targets = like.new_zeros(batch, self.slots, self.horizon, 10)
            self.age = torch.zeros(batch, self.slots, dtype=torch.long, device=like.device)
            self.valid = torch.zeros(batch, self.slots, dtype=torch.bool, device=like.device)
            return
        self.valid = self.valid & ~done[:, None]
        self.age = torch.where(done[:, None], 0, self.age)

    def needs_chunk(self) -> torch.Tensor:
        """(B,) bool: rows that must receive a new chunk before ``act`` this step."""
        if self.mode != "none":
            return torch.ones_like(self.valid[:, 0])
        return ~self.valid[:, 0] | (self.age[:, 0] >= self.exec_horizon)

    def add(self, targets: torch.Tensor, rows: torch.Tensor) -> None:
        """targets: (B, H, 10) absolute targets of chunks predicted now; only ``rows`` (B,) bool take them."""
        keep = rows[:, None, None, None]
        shifted = torch.roll(self.targets, 1, dims=1)  # oldest slot falls off the end
        shifted[:, 0] = targets.to(shifted.dtype)
        self.targets = torch.where(keep, shifted, self.targets)
        age = torch.roll(self.age, 1, dims=1)
        age[:, 0] = 0
        valid = torch.roll(self.valid, 1, dims=1)
        valid[:, 0] = True
        self.age = torch.where(rows[:, None], age, self.age)
        self.valid = torch.where(rows[:, None], valid, self.valid)

    def act(self, ee: torch.Tensor) -> torch.Tensor:
        """ee: (B, >=9) current pose -> (B, 10) delta action; then one step passes."""
        limit = min(self.exec_horizon, self.horizon)
        usable = self.valid & (self.age < limit)  # (B, S)
        if not bool(usable.any(-1).all()):
            raise RuntimeError("no chunk covers this step: call add() for the rows needs_chunk() names")
        idx = self.age.clamp(max=self.horizon - 1)  # (B, S) action index within each chunk
        b, s = idx.shape
        dev = idx.device
        cand = self.targets[torch.arange(b, device=dev)[:, None], torch.arange(s, device=dev)[None, :], idx]
        # cand: (B, S, 10) the target each stored chunk holds for this step
        if self.mode == "exp":
            older = (usable[:, None, :] & (self.age[:, None, :] > self.age[:, :, None])).sum(-1)  # (B, S)
            weights = torch.exp(-self.k * older.to(cand.dtype))
        else:
            weights = torch.ones_like(idx, dtype=cand.dtype)
        weights = weights * usable
        target = blend_targets(cand, weights)  # (B, 10)
        self.age = self.age + self.valid.long()
        return geometry.delta_action(ee, target)

"""A deterministic TorchRL env with the world's keys, for evaluator tests (never shipped).

Episode length is fixed by the layout seed: the episode ends at step 2 + seed % 4, successfully when
the task index is even; odd tasks never succeed and run into the time limit.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase, SerialEnv


class FakeTaskEnv(EnvBase):
    total_steps = 0  # physics steps over all instances, to check that done envs are not stepped

    def __init__(self, cameras=("primary", "wrist"), image_size=8, max_steps=10):
        super().__init__(batch_size=torch.Size([]))
        self.cameras, self.size, self.max_steps = sorted(cameras), image_size, max_steps
        pix = {c: Bounded(0, 255, (image_size, image_size, 3), dtype=torch.uint8) for c in self.cameras}
        self.observation_spec = Composite(
            pixels=Composite(pix), proprio=Unbounded((10,)), instruction=NonTensor(shape=()),
            task=NonTensor(shape=()), score=Unbounded((1,)), success=Unbounded((1,), dtype=torch.bool))
        self.action_spec = Unbounded((10,))
        self.reward_spec = Unbounded((1,))
        flag = lambda: Bounded(0, 1, (1,), dtype=torch.bool)
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag())  # as the world's

    def _obs(self):
        pix = {c: torch.full((self.size, self.size, 3), (self.t * 20) % 255, dtype=torch.uint8)
               for c in self.cameras}
        return TensorDict({"pixels": pix, "proprio": torch.zeros(10), "instruction": f"do task {self.task}",
                           "task": f"task{self.task}"}, batch_size=[])

    def _reset(self, td):
        self.task = int(td["reset_task_index"]) if td is not None and "reset_task_index" in td.keys() else 0
        seed = int(td["reset_episode_seed"]) if td is not None and "reset_episode_seed" in td.keys() else 0
        self.end = 2 + seed % 4
        self.t = 0
        out = self._obs()
        out.update({"score": torch.zeros(1), "success": torch.zeros(1, dtype=torch.bool),
                    "done": torch.zeros(1, dtype=torch.bool), "terminated": torch.zeros(1, dtype=torch.bool),
                    "truncated": torch.zeros(1, dtype=torch.bool)})
        return out

    def _step(self, td):
        self.t += 1
        FakeTaskEnv.total_steps += 1
        win = self.task % 2 == 0 and self.t >= self.end
        trunc = self.t >= self.max_steps and not win
        out = self._obs()
        out.update({"reward": torch.full((1,), float(win)), "score": torch.full((1,), float(win)),
                    "success": torch.tensor([win]), "terminated": torch.tensor([win]),
                    "truncated": torch.tensor([trunc]), "done": torch.tensor([win or trunc])})
        return out

    def _set_seed(self, seed):
        return seed


def make_fake_batched(n, **kw):
    return SerialEnv(n, lambda: FakeTaskEnv(**kw))

"""TorchRL EnvBase over TabletopTaskEnv, plus the batched (Serial/Parallel) constructors.

Keys (batch dims omitted)::

    ("pixels", cam)   uint8 (H, W, 3), one per camera, cameras in sorted order
    "proprio"         float32 (10,)  ee xyz, first two rows of R, gripper closure in [0, 1]
    "instruction"     NonTensor str  the episode's instruction
    "task"            NonTensor str  the task's name
    "task_index"      int64 ()       which task of the suite this episode runs
    "episode_seed"    int64 ()       its layout seed
    "score"           float32 (1,)   the paper's score so far (0, 0.5, 1)
    "success"         bool (1,)
    "state"           float32 (STATE_DIM,)  privileged task state (envs.state; the oracle-state policy)
    "end_reason"      int64 ()       why the episode ended: an index into scoring.END_REASONS, -1 while
                      it runs
    "lift_step"       int64 ()       first step the pnp target was lifted (-1: not yet)
    "grasp_xy"        float32 ()     xy distance (m) gripper-target at the first closing command (NaN:
                      none yet)
    "expert_action", "expert_target"  float32 (10,)  only with expert=True: the privileged expert's
                      action for the current frame and its absolute target pose
    "action"          float32 (10,)  geometry.delta_action(ee, absolute target), absolute gripper
    ("next", "reward") float32 (1,) (score increments: an episode's rewards sum to its score),
    done / terminated / truncated bool (1,)

Choosing episodes (deterministic evaluation), in order of precedence:

1. reset tensordict keys: ``env.reset(TensorDict({"reset_task_index": i, "reset_episode_seed": s}, []))``
   (batched: one entry per sub-env, works through SerialEnv and ParallelEnv). They are one-shot
   requests; outputs always carry -1 under these keys ("not chosen"), so a Collector's auto-resets
   do not replay the episode.
2. reset arguments: ``env.reset(task_index=i, episode_seed=s)``; batched envs take one dict per
   sub-env: ``benv.reset(list_of_kwargs=[{"task_index": i, "episode_seed": s}, ...])``.
3. a schedule: ``episodes=[(task_index, episode_seed), ...]`` at construction; each reset without a
   request takes the next pair, cycling, so a Collector's auto-resets follow it too.
   ``make_batched_env(..., episodes=...)`` deals them round robin (sub-env i gets episodes[i::n]).
4. otherwise both are drawn from the env's generator, seeded by ``seed`` / ``set_seed``.
The episode actually run is reported under "task_index" and "episode_seed".

The scorer's own words for why an episode ended (placed, picked up a distractor, physics diverged,
...) are ``env.last_reason``; divergence is also logged as a warning. It is not a key: every NonTensor
key costs ~2 ms a step; the categorised reason travels as the integer "end_reason" instead.

Demos: build with ``expert=True`` and roll out ``expert_policy`` (it copies "expert_action" into
"action"); the matching absolute targets are in "expert_target".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv

from otter_exp.envs.catalog import DEFAULT_SPLIT, Split
from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.envs.scene import CAMERAS
from otter_exp.envs.scoring import END_REASONS
from otter_exp.envs.state import STATE_DIM

TASK_KEY, SEED_KEY = "reset_task_index", "reset_episode_seed"
ACTION_LOW = np.array([-0.2] * 3 + [-1.0] * 6 + [0.0], dtype=np.float32)
ACTION_HIGH = np.array([0.2] * 3 + [1.0] * 6 + [1.0], dtype=np.float32)


class TabletopEnv(EnvBase):
    """One tabletop env (batch_size []); see the module docstring for keys and episode choice."""

    batch_locked = True

    def __init__(
        self,
        task_suite: str,
        *,
        seed: int = 0,
        image_size: int = 96,
        cameras: Sequence[str] = CAMERAS,
        max_steps: int = 120,
        control_hz: float = 10.0,
        split: Split = DEFAULT_SPLIT,
        embodiment: str | None = None,
        distractors: tuple[int, int] | None = None,
        episodes: Sequence[tuple[int, int]] | None = None,
        expert: bool = False,
        device: str | torch.device = "cpu",
    ):
        super().__init__(device=device, batch_size=torch.Size([]))
        self.core = TabletopTaskEnv(
            task_suite,
            seed=seed,
            image_size=image_size,
            cameras=tuple(cameras),
            max_steps=max_steps,
            control_hz=control_hz,
            split=split,
            embodiment=embodiment,
            distractors=distractors,
        )
        self.cameras = self.core.cameras
        self.expert = bool(expert)
        self._schedule = [(int(t), int(s)) for t, s in (episodes or [])]
        for t, _ in self._schedule:
            self.core.suite.task(t)  # fail early on a bad index
        self._next = 0
        self._make_specs(image_size)

    # ------------------------------------------------------------------ specs
    def _make_specs(self, size: int) -> None:
        pix = Composite(
            {
                c: Bounded(0, 255, shape=(size, size, 3), dtype=torch.uint8, device=self.device)
                for c in self.cameras
            },
            device=self.device,
        )
        obs = {
            "pixels": pix,
            "proprio": Unbounded(shape=(10,), dtype=torch.float32, device=self.device),
            "instruction": NonTensor(shape=(), example_data="", device=self.device),
            "task": NonTensor(shape=(), example_data="", device=self.device),
            "task_index": Unbounded(shape=(), dtype=torch.int64, device=self.device),
            "episode_seed": Unbounded(shape=(), dtype=torch.int64, device=self.device),
            "score": Unbounded(shape=(1,), dtype=torch.float32, device=self.device),
            "success": Bounded(0, 1, shape=(1,), dtype=torch.bool, device=self.device),
            "state": Unbounded(shape=(STATE_DIM,), dtype=torch.float32, device=self.device),
            "end_reason": Unbounded(shape=(), dtype=torch.int64, device=self.device),
            "lift_step": Unbounded(shape=(), dtype=torch.int64, device=self.device),
            "grasp_xy": Unbounded(shape=(), dtype=torch.float32, device=self.device),
            # Reset requests travel as observations (always -1 in outputs) so that ParallelEnv's
            # shared buffers carry them to the workers.
            TASK_KEY: Unbounded(shape=(), dtype=torch.int64, device=self.device),
            SEED_KEY: Unbounded(shape=(), dtype=torch.int64, device=self.device),
        }
        if self.expert:
            obs["expert_action"] = Unbounded(shape=(10,), dtype=torch.float32, device=self.device)
            obs["expert_target"] = Unbounded(shape=(10,), dtype=torch.float32, device=self.device)
        self.observation_spec = Composite(obs, device=self.device)
        self.action_spec = Bounded(
            torch.as_tensor(ACTION_LOW),
            torch.as_tensor(ACTION_HIGH),
            shape=(10,),
            dtype=torch.float32,
            device=self.device,
        )
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            done=Bounded(0, 1, shape=(1,), dtype=torch.bool, device=self.device),
            terminated=Bounded(0, 1, shape=(1,), dtype=torch.bool, device=self.device),
            truncated=Bounded(0, 1, shape=(1,), dtype=torch.bool, device=self.device),
            device=self.device,
        )

    # ------------------------------------------------------------------ TorchRL hooks
    def _set_seed(self, seed: int | None) -> None:
        self.core.seed(0 if seed is None else int(seed))

    def _reset(
        self,
        tensordict: TensorDictBase | None = None,
        task_index: int | None = None,
        episode_seed: int | None = None,
        **kwargs,
    ) -> TensorDictBase:
        if tensordict is not None:  # one-shot requests; -1 (what every output echoes) means "not chosen"
            t, e = tensordict.get(TASK_KEY, None), tensordict.get(SEED_KEY, None)
            if t is not None and int(t) >= 0:
                task_index = int(t)
            if e is not None and int(e) >= 0:
                episode_seed = int(e)
        if self._schedule and task_index is None and episode_seed is None:
            task_index, episode_seed = self._schedule[self._next % len(self._schedule)]
            self._next += 1
        obs = self.core.reset(task_index=task_index, episode_seed=episode_seed)
        zero = torch.zeros(1, dtype=torch.bool, device=self.device)
        td = self._obs_td(obs, score=0.0, success=False, reason="")
        td.update({"done": zero.clone(), "terminated": zero.clone(), "truncated": zero.clone()})
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().to("cpu", torch.float64).numpy()
        r = self.core.step(action)
        td = self._obs_td(r.obs, score=r.score, success=r.success, reason=r.reason)
        done = r.terminated or r.truncated
        td.update(
            {
                "reward": torch.tensor([r.reward], dtype=torch.float32, device=self.device),
                "done": torch.tensor([done], device=self.device),
                "terminated": torch.tensor([r.terminated], device=self.device),
                "truncated": torch.tensor([r.truncated], device=self.device),
            }
        )
        return td

    def _obs_td(self, obs: dict, score: float, success: bool, reason: str) -> TensorDict:
        dev = self.device
        scorer = self.core.scorer
        data = {
            "pixels": {c: torch.from_numpy(obs["pixels"][c]).to(dev) for c in self.cameras},
            "proprio": torch.from_numpy(obs["proprio"]).to(dev),
            "instruction": obs["instruction"],
            "task": obs["task"],
            "task_index": torch.tensor(self.core.task_index, dtype=torch.int64, device=dev),
            "episode_seed": torch.tensor(self.core.episode_seed, dtype=torch.int64, device=dev),
            "score": torch.tensor([score], dtype=torch.float32, device=dev),
            "success": torch.tensor([success], device=dev),
            "state": torch.from_numpy(obs["state"]).to(dev),
            "end_reason": torch.tensor(_reason_index(self.core.end_reason), dtype=torch.int64, device=dev),
            "lift_step": torch.tensor(scorer.lift_step if scorer else -1, dtype=torch.int64, device=dev),
            "grasp_xy": torch.tensor(scorer.grasp_xy if scorer else float("nan"), dtype=torch.float32,
                                     device=dev),
            TASK_KEY: torch.tensor(-1, dtype=torch.int64, device=dev),
            SEED_KEY: torch.tensor(-1, dtype=torch.int64, device=dev),
        }
        if self.expert:
            if self.core.reason:  # diverged: nothing sensible to imitate
                a = t = np.zeros(10, np.float32)
            else:
                a, t = self.core.expert_action()
            data["expert_action"] = torch.from_numpy(a).to(dev)
            data["expert_target"] = torch.from_numpy(t).to(dev)
        return TensorDict(data, batch_size=[], device=dev)

    # ------------------------------------------------------------------ extras
    @property
    def suite(self):
        return self.core.suite

    @property
    def last_reason(self) -> str:
        return self.core.scorer.status.reason if self.core.scorer else ""

    @property
    def instruction(self) -> str:
        return self.core.instruction

    def expert_action(self) -> tuple[np.ndarray, np.ndarray]:
        """(action (10,), absolute target (10,)) of the privileged expert for the current frame.

        Advances the expert's plan: call it once per step, and not together with expert=True (whose
        observations already call it)."""
        if self.expert:
            raise RuntimeError(
                "this env computes the expert in its observations (expert=True): read "
                "'expert_action' / 'expert_target' instead"
            )
        return self.core.expert_action()

    def render_frame(self, camera: str = "primary", size: int | None = None) -> np.ndarray:
        """An extra (e.g. video) frame of the current state: uint8 (H, W, 3)."""
        return self.core.scene.render(camera, size=size)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.core.close()
        super().close(raise_if_closed=raise_if_closed)


def _reason_index(reason: str) -> int:
    return END_REASONS.index(reason) if reason else -1


def expert_policy(td: TensorDictBase) -> TensorDictBase:
    """Policy for demo collection with an env built with expert=True: act as the expert does."""
    td.set("action", td.get("expert_action").clone())
    return td


def make_env(
    task_suite: str = "pnp_train",
    *,
    seed: int = 0,
    image_size: int = 96,
    cameras: Sequence[str] = CAMERAS,
    max_steps: int = 120,
    **kwargs,
) -> TabletopEnv:
    """One TorchRL env over a named suite (see tasks.list_suites()). Extra kwargs: control_hz, split,
    embodiment, distractors ((lo, hi) per scene, TasksConfig.distractors), episodes, expert, device."""
    return TabletopEnv(
        task_suite, seed=seed, image_size=image_size, cameras=cameras, max_steps=max_steps, **kwargs
    )


class _EnvFactory:
    """Picklable constructor of sub-env i (ParallelEnv ships it to worker processes)."""

    def __init__(self, task_suite: str, seed: int, episodes, kwargs: dict):
        self.task_suite, self.seed, self.episodes, self.env_kwargs = task_suite, seed, episodes, kwargs

    def __call__(self) -> TabletopEnv:
        return make_env(self.task_suite, seed=self.seed, episodes=self.episodes, **self.env_kwargs)


def make_batched_env(
    task_suite: str,
    num_envs: int,
    parallel: bool = False,
    *,
    seed: int = 0,
    episodes: Sequence[tuple[int, int]] | None = None,
    **kwargs,
) -> SerialEnv | ParallelEnv:
    """num_envs envs in a SerialEnv (default: measured faster on 2 cores, see benchmarks/bench_env.py)
    or a ParallelEnv. Sub-env i is seeded seed + i and gets episodes[i::num_envs]."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if episodes is not None and len(episodes) < num_envs:
        raise ValueError(f"{len(episodes)} scheduled episodes cannot be dealt to {num_envs} envs")
    fns = [
        _EnvFactory(task_suite, seed + i, None if episodes is None else list(episodes)[i::num_envs], kwargs)
        for i in range(num_envs)
    ]
    if parallel:
        return ParallelEnv(num_envs, fns, mp_start_method="spawn")
    return SerialEnv(num_envs, fns)

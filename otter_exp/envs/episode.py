"""One task-suite episode loop in plain numpy: reset, step, score, expert. TorchRL wraps it.

Episode selection is explicit: ``reset(task_index, episode_seed)`` picks the suite's task and the
layout seed; either left as None is drawn from the env's own generator (seeded at construction),
so a fixed env seed replays the same episode sequence.

Control at ``control_hz`` (10 Hz): an action is ``geometry.delta_action(ee, target)``; the env turns
it back into the absolute target with the current ee pose, clips the position to the workspace and
the step length to MAX_STEP_M, and drives the mocap weld and fingers for one control period.
Physics divergence or a MuJoCo warning ends the episode as a failure with ``reason`` set.

Each observation also carries ``state``, the privileged task state of ``envs.state`` (float32
(STATE_DIM,), zeros for primitives it does not describe), for the oracle-state policy. When an episode
ends, ``end_reason`` says why (one of ``scoring.END_REASONS``); ``scorer.lift_step`` and
``scorer.grasp_xy`` say when the target was first lifted and how far the first grasp was from it.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from otter_exp import geometry
from otter_exp.envs import scene_model as sm
from otter_exp.envs.catalog import DEFAULT_SPLIT, Split
from otter_exp.envs.experts import Expert
from otter_exp.envs.layouts import Layout, sample_layout
from otter_exp.envs.scene import CAMERAS, TabletopScene
from otter_exp.envs.scoring import Scorer
from otter_exp.envs.state import privileged_state
from otter_exp.envs.tasks import Suite, Task, get_suite

WORKSPACE_LO = np.array([-0.4, -0.4, 0.02])
WORKSPACE_HI = np.array([0.4, 0.4, 0.4])
log = logging.getLogger(__name__)

MAX_STEP_M = 0.08  # largest commanded translation per control step


@dataclass
class StepResult:
    obs: dict
    reward: float
    terminated: bool
    truncated: bool
    score: float
    success: bool
    reason: str


class TabletopTaskEnv:
    """A suite of tasks on one TabletopScene."""

    def __init__(
        self,
        task_suite: str | Suite,
        *,
        seed: int = 0,
        image_size: int = 96,
        cameras: tuple[str, ...] = CAMERAS,
        max_steps: int = 120,
        control_hz: float = 10.0,
        split: Split = DEFAULT_SPLIT,
        embodiment: str | None = None,
        distractors: tuple[int, int] | None = None,
        render: bool = True,
    ):
        self.suite = get_suite(task_suite, split) if isinstance(task_suite, str) else task_suite
        for c in cameras:
            if c not in CAMERAS:
                raise KeyError(f"unknown camera {c!r}; known cameras: {', '.join(CAMERAS)}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        self.cameras = tuple(sorted(cameras))
        self.max_steps = int(max_steps)
        self.substeps = max(1, round(1.0 / (control_hz * sm.TIMESTEP)))
        self.embodiment = embodiment  # overrides the tasks' own embodiment when set
        if distractors is not None:
            lo, hi = (int(d) for d in distractors)
            if not 0 <= lo <= hi <= 4:
                raise ValueError(f"distractors must be (lo, hi) with 0 <= lo <= hi <= 4, got {distractors}")
            self.distractors = (lo, hi)
        else:
            self.distractors = None  # each task's own range
        self.render_images = render
        self.scene = TabletopScene(image_size=image_size)
        self.rng = np.random.default_rng(seed)
        self.task: Task | None = None
        self.layout: Layout | None = None
        self.task_index = -1
        self.episode_seed = -1
        self.instruction = ""
        self.steps = 0
        self.scorer: Scorer | None = None
        self.expert: Expert | None = None
        self.reason = ""
        self.end_reason = ""  # why the episode ended (scoring.END_REASONS), "" while it runs

    def seed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ episode
    def reset(self, task_index: int | None = None, episode_seed: int | None = None) -> dict:
        if task_index is None or task_index < 0:
            task_index = int(self.rng.integers(len(self.suite)))
        if episode_seed is None or episode_seed < 0:
            episode_seed = int(self.rng.integers(2**31 - 1))
        self.task = self.suite.task(int(task_index))
        if self.distractors is not None:
            self.task = dataclasses.replace(self.task, num_distractors=self.distractors)
        self.task_index, self.episode_seed = int(task_index), int(episode_seed)
        self.layout = sample_layout(self.task, self.episode_seed)
        self.scene.set_embodiment(self.embodiment or self.task.embodiment)
        self.layout.place_into(self.scene)
        pick = np.random.default_rng([self.episode_seed, 15485863]).integers(len(self.task.phrasings))
        self.instruction = self.task.phrasings[int(pick)]
        self.reason = self.scene.step(self.substeps)  # let contacts settle before the first frame
        self.steps = 0
        self.end_reason = ""
        self.scorer = Scorer(self.task, self.layout, self.scene)
        self.expert = Expert(self.scene, self.task, self.layout, self.episode_seed)
        return self.observe()

    def step(self, action) -> StepResult:
        scene = self.scene
        action = np.asarray(action, dtype=np.float64).reshape(10)
        if not self.reason and not np.isfinite(action).all():
            self.reason = "non-finite action"
        if not self.reason:
            ee = scene.gripper_pose10().astype(np.float64)
            target = geometry.absolute_target(ee, action)
            pos = target[:3]
            step = pos - ee[:3]
            n = np.linalg.norm(step)
            if n > MAX_STEP_M:
                pos = ee[:3] + step * (MAX_STEP_M / n)
            pos = np.clip(pos, WORKSPACE_LO, WORKSPACE_HI)
            rot = geometry.rot6d_to_matrix(target[3:9])
            scene.set_gripper_target(pos, rot, float(target[9]))
            self.scorer.note_command(float(target[9]))
            self.reason = scene.step(self.substeps)
        self.steps += 1
        prev = self.scorer.status.score
        if self.reason:
            st = self.scorer.status
            if not st.done:
                log.warning(
                    "episode failed: task %s seed %d step %d: %s",
                    self.task.name,
                    self.episode_seed,
                    self.steps,
                    self.reason,
                )
            st = self.scorer.fail(self.reason)
        else:
            st = self.scorer.update()
        terminated = bool(st.done)
        truncated = bool(not terminated and self.steps >= self.max_steps)
        if not self.end_reason and (terminated or truncated):
            self.end_reason = self.scorer.end_reason(truncated)
        return StepResult(
            self.observe(),
            float(st.score - prev),
            terminated,
            truncated,
            float(st.score),
            bool(st.success),
            st.reason,
        )

    def observe(self) -> dict:
        pixels = {}
        if self.render_images and not self.reason:
            pixels = {c: self.scene.render(c) for c in self.cameras}
        elif self.render_images:  # diverged: keep shapes, show nothing
            s = self.scene.image_size
            pixels = {c: np.zeros((s, s, 3), np.uint8) for c in self.cameras}
        proprio = self.scene.gripper_pose10()
        if not np.isfinite(proprio).all():
            proprio = np.zeros(10, np.float32)
        state = privileged_state(self.scene, self.layout, self.task.primitive)
        return {"pixels": pixels, "proprio": proprio, "state": state, "instruction": self.instruction,
                "task": self.task.name}

    def frame_snapshot(self) -> dict[str, np.ndarray]:
        """What ``observe`` would render now, kept for ``render_snapshot`` (the scene's DRAW_FIELDS)."""
        return self.scene.snapshot()

    def render_snapshot(self, snapshot: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """camera -> uint8 (H, W, 3): the frames ``observe`` would have rendered at ``frame_snapshot``."""
        return {c: self.scene.render(c, snapshot=snapshot) for c in self.cameras}

    def expert_action(self) -> tuple[np.ndarray, np.ndarray]:
        """(action (10,), absolute target (10,)) float32 of the privileged expert for this step."""
        if self.expert is None:
            raise RuntimeError("reset the env before asking for an expert action")
        return self.expert.act()

    def close(self) -> None:
        self.scene.close()

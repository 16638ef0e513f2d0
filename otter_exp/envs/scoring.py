"""Scoring per primitive, as in the paper's appendix, from privileged scene state.

pick and place: 0.5 once the target is picked up, 1 once it also rests in the target place;
picking up a distractor first scores 0 and ends the episode. Poke, pour, drawer: 1 or 0.

A Scorer is created per episode and ``update``-d after every control step; it returns the current
score and whether the episode is over (success, or a failure that cannot be undone).

It also keeps why an episode failed, for the evaluation's tables: ``end_reason(truncated)`` maps the
end to one of END_REASONS; ``lift_step`` is the first step the pnp target was lifted (-1: never);
``grasp_xy`` the xy distance (m) between gripper and target at the first step whose command closes
the gripper (NaN: it never closed), reported by the env through ``note_command``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from otter_exp.envs import catalog
from otter_exp.envs import scene_model as sm
from otter_exp.envs.layouts import Layout
from otter_exp.envs.tasks import Task

LIFT = 0.03  # an object counts as picked up this far above its resting height, near the gripper
NEAR_GRIPPER = 0.07
DISTURB = 0.03  # poke: other objects must stay within this of where they stood
BALL_FRACTION = 0.5  # pour: more than this fraction of the balls must land in the bowl
DRAWER_OPEN, DRAWER_CLOSED = 0.75, 0.1
GRIP_CLOSED = 0.5  # a commanded gripper value at or above this closes the fingers

# Why an episode ended. "wrong object": a distractor was picked up first; "time limit after lift":
# the target is still held at the time limit; "lifted and dropped": it was lifted, and is no longer held
# at the time limit; "time limit": primitives without a lift (poke, pour, drawer).
END_REASONS = ("success", "never lifted", "lifted and dropped", "wrong object", "time limit after lift",
               "disturbed", "time limit", "physics failure")


@dataclass
class Status:
    score: float = 0.0
    success: bool = False
    done: bool = False
    reason: str = ""


class Scorer:
    def __init__(self, task: Task, layout: Layout, scene):
        self.task, self.layout, self.scene = task, layout, scene
        self.rest = scene.object_positions().copy()  # (N, 3) at the episode start
        self.status = Status()
        self.picked: int | None = None  # first object picked up
        self.steps = 0  # updates so far (one per control step)
        self.lift_step = -1  # pnp: first step the target was lifted
        self.grasp_xy = float("nan")  # xy distance gripper-target when the gripper was first closed
        self.physics_failure = False

    def target_pos(self) -> np.ndarray | None:
        """The point the first grasp is measured against: the target object (pnp, poke), the cup
        (pour), the drawer handle; None when the task has nothing to act on."""
        p = self.task.primitive
        if p in ("pnp", "poke"):
            has = self.layout.has_target_object and self.layout.objects
            return self.scene.object_pose(0)[0] if has else None
        if p == "pour":
            return self.scene.container_pos(0)
        return self.scene.drawer_handle_pos() if self.scene.drawer is not None else None

    def note_command(self, grip: float) -> None:
        """Called with each step's commanded gripper value, before the physics runs."""
        if math.isnan(self.grasp_xy) and grip >= GRIP_CLOSED:
            target = self.target_pos()
            if target is not None:
                self.grasp_xy = float(np.linalg.norm(self.scene.gripper_pos()[:2] - target[:2]))

    def fail(self, reason: str) -> Status:
        """End the episode as a physics failure (divergence, a MuJoCo warning, a non-finite action)."""
        st = self.status
        st.score, st.success, st.done, st.reason = 0.0, False, True, reason
        self.physics_failure = True
        return st

    def held(self) -> bool:
        """Whether the pnp target is lifted and near the gripper now."""
        return bool(self.layout.objects) and bool(self._lifted()[0])

    def end_reason(self, truncated: bool) -> str:
        """One of END_REASONS for an episode that ended now ("" while it runs on)."""
        st = self.status
        if self.physics_failure:
            return "physics failure"
        if st.success:
            return "success"
        if st.done:
            return {"picked up a distractor": "wrong object", "disturbed another object": "disturbed"}.get(
                st.reason, "physics failure")
        if not truncated:
            return ""
        if self.task.primitive != "pnp":
            return "time limit"
        if self.lift_step < 0:
            return "never lifted"
        return "time limit after lift" if self.held() else "lifted and dropped"

    def _lifted(self) -> np.ndarray:
        pos = self.scene.object_positions()
        near = np.linalg.norm(pos - self.scene.gripper_pos()[None], axis=-1) < NEAR_GRIPPER
        return (pos[:, 2] > self.rest[:, 2] + LIFT) & near

    def update(self) -> Status:
        st = self.status
        if st.done:
            return st
        self.steps += 1
        getattr(self, f"_update_{self.task.primitive}")(st)
        return st

    def _update_pnp(self, st: Status) -> None:
        if self.picked is None:
            lifted = np.flatnonzero(self._lifted())
            if 0 in lifted:
                self.lift_step = self.steps
            if len(lifted):
                self.picked = int(lifted[0]) if 0 not in lifted else 0
                if self.picked != 0:
                    st.score, st.done, st.reason = 0.0, True, "picked up a distractor"
                    return
                st.score = 0.5
        if self.picked == 0 and self._in_place(0):
            st.score, st.success, st.done, st.reason = 1.0, True, True, "placed"

    def _in_place(self, i: int) -> bool:
        scene = self.scene
        pos, _ = scene.object_pose(i)
        c = self.layout.containers[0]
        cpos = scene.container_pos(0)
        radius = catalog.CONTAINERS[c.kind]["radius"]
        height = catalog.CONTAINERS[c.kind]["height"]
        if np.linalg.norm(pos[:2] - cpos[:2]) > radius - 0.008:
            return False
        half_z = catalog.shape_half_extents(self.layout.objects[i].shape, self.layout.objects[i].size)[2]
        resting = pos[2] < cpos[2] + max(height, 0.01) + 2 * half_z + 0.01
        released = scene.finger_opening() > 0.6 * sm.FINGER_TRAVEL
        return bool(resting and released)

    def _update_poke(self, st: Status) -> None:
        scene = self.scene
        moved = np.linalg.norm(scene.object_positions()[1:, :2] - self.rest[1:, :2], axis=-1)
        if (moved > DISTURB).any():
            st.done, st.reason = True, "disturbed another object"
            return
        target_geoms = set(scene.object_slots[0]["geoms"])
        if scene.gripper_closure() > 0.7 and scene.contacts_with(set(scene.finger_geoms), target_geoms):
            st.score, st.success, st.done, st.reason = 1.0, True, True, "poked"

    def _update_pour(self, st: Status) -> None:
        scene = self.scene
        balls = scene.ball_positions()
        mine = np.array(scene.ball_cup) == 0
        bowl = scene.container_pos(1)
        r = catalog.CONTAINERS["bowl"]["radius"] - 0.006
        h = catalog.CONTAINERS["bowl"]["height"]
        inside = (np.linalg.norm(balls[:, :2] - bowl[None, :2], axis=-1) < r) & (balls[:, 2] < bowl[2] + h)
        if inside[mine].sum() > BALL_FRACTION * mine.sum():
            st.score, st.success, st.done, st.reason = 1.0, True, True, "poured"

    def _update_drawer(self, st: Status) -> None:
        opening = self.scene.drawer_opening()
        if (self.task.goal == "open" and opening >= DRAWER_OPEN) or (
            self.task.goal == "close" and opening <= DRAWER_CLOSED
        ):
            st.score, st.success, st.done = 1.0, True, True
            st.reason = "drawer opened" if self.task.goal == "open" else "drawer closed"

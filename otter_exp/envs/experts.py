"""Scripted experts from privileged state, one plan per primitive, with noise and varied paths.

An expert is a list of phases; each phase, when it starts, reads the scene and yields a waypoint
(position, rotation, gripper, hold steps). The expert keeps its own commanded target and moves it
towards the waypoint at a per-episode speed, so the commanded path is smooth even though the
gripper lags behind it. Noise: per-episode speeds, approach heights, an optional via point that
bends the approach path, grasp yaw jitter, millimetre waypoint jitter and per-step jitter.

``Expert.act()`` returns ``(action (10,), target (10,))`` as float32: the absolute target pose
[xyz, first two rows of R, gripper] and the action ``geometry.delta_action(ee, target)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from otter_exp import geometry
from otter_exp.envs import catalog
from otter_exp.envs import scene_model as sm
from otter_exp.envs.layouts import Layout
from otter_exp.envs.scene import TabletopScene, gripper_rotation
from otter_exp.envs.tasks import Task

CARRY_Z = 0.15
MIN_TCP_Z = 0.032  # fingertips stay above the table


@dataclass
class Waypoint:
    pos: np.ndarray
    rot: np.ndarray
    grip: float
    hold: int = 0  # extra steps to stay once reached
    speed: float = 1.0  # multiplier of the episode's speed
    settle: float = 0.0  # wait until the real gripper is this close (m); 0 = do not wait


def _yaw_of(quat: np.ndarray) -> float:
    m = geometry.quat_to_matrix(np.asarray(quat, dtype=float))
    return math.atan2(m[1, 0], m[0, 0])


def _wrap(a: float, period: float) -> float:
    """a folded into [-period/2, period/2)."""
    return (a + period / 2) % period - period / 2


def grasp_yaw(shape: str, obj_yaw: float, rng: np.random.Generator) -> float:
    """Gripper yaw that closes the fingers across the object's short horizontal axis."""
    geom = catalog.SHAPES[shape]["geom"]
    if shape == "cube":
        return _wrap(obj_yaw, math.pi / 2) + rng.normal(0, 0.05)
    if geom in ("box", "ellipsoid"):  # long along the object's x: fingers close along its y
        return _wrap(obj_yaw, math.pi) + rng.normal(0, 0.05)
    return float(rng.uniform(-0.5, 0.5))  # round in the table plane


def _rotate_towards(r: np.ndarray, goal: np.ndarray, max_angle: float) -> np.ndarray:
    """Rotation at most max_angle (rad) from r along the geodesic to goal."""
    rel = r.T @ goal
    cos = np.clip((np.trace(rel) - 1) / 2, -1.0, 1.0)
    angle = math.acos(cos)
    if angle <= max_angle or angle < 1e-6:
        return goal.copy()
    axis = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
    n = np.linalg.norm(axis)
    if n < 1e-8:  # angle near pi: any perpendicular axis of the symmetric part
        w, v = np.linalg.eigh(rel + rel.T)
        axis = v[:, np.argmax(w)]
    else:
        axis = axis / n
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = max_angle
    step = np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * (k @ k)
    return r @ step


class Expert:
    """Drives one episode of ``task`` in ``scene`` (already placed with ``layout``)."""

    def __init__(self, scene: TabletopScene, task: Task, layout: Layout, seed: int):
        self.scene, self.task, self.layout = scene, task, layout
        self.rng = np.random.default_rng([int(seed), 104729])
        self.speed = float(self.rng.uniform(0.026, 0.04))  # m per control step
        self.turn = float(self.rng.uniform(0.22, 0.32))  # rad per control step
        self.jitter = 0.0012
        self.pos = scene.gripper_pos()
        self.rot = scene.gripper_rot()
        self.grip = 0.0
        self.phases: list[Callable[[], Waypoint]] = getattr(self, f"_plan_{task.primitive}")()
        self.phase = -1
        self.wp: Waypoint | None = None
        self.held = 0
        self.waited = 0
        self._next_phase()

    # ------------------------------------------------------------------ running
    def _next_phase(self) -> None:
        self.phase += 1
        self.held = self.waited = 0
        if self.phase < len(self.phases):
            self.wp = self.phases[self.phase]()
        else:  # plan finished: hold where we are
            self.wp = Waypoint(self.pos.copy(), self.rot.copy(), self.grip, hold=10**9)

    @property
    def done(self) -> bool:
        return self.phase >= len(self.phases)

    def act(self) -> tuple[np.ndarray, np.ndarray]:
        wp = self.wp
        reached = self._advance(wp)
        if reached:
            close = np.linalg.norm(self.scene.gripper_pos() - wp.pos) < wp.settle if wp.settle else True
            if close or self.waited > 8:
                if self.held >= wp.hold:
                    self._next_phase()
                self.held += 1
            else:
                self.waited += 1
        pos = self.pos + self.rng.normal(0, self.jitter, 3)
        target = np.concatenate([pos, self.rot[:2].reshape(6), [self.grip]])
        ee = self.scene.gripper_pose10().astype(np.float64)
        action = geometry.delta_action(ee, target)
        return action.astype(np.float32), target.astype(np.float32)

    def _advance(self, wp: Waypoint) -> bool:
        d = wp.pos - self.pos
        dist = float(np.linalg.norm(d))
        v = self.speed * wp.speed
        self.pos = wp.pos.copy() if dist <= v else self.pos + d * (v / dist)
        self.rot = _rotate_towards(self.rot, wp.rot, self.turn * min(wp.speed * 1.5, 1.0))
        self.grip = wp.grip
        return dist <= v and np.allclose(self.rot, wp.rot, atol=1e-6)

    # ------------------------------------------------------------------ helpers
    def _n(self, sigma: float, k: int = 3) -> np.ndarray:
        return self.rng.normal(0.0, sigma, k)

    def _via(self, goal_fn: Callable[[], np.ndarray], grip: float, rot_fn) -> list[Callable[[], Waypoint]]:
        """With probability 1/2, a via point that bends the path towards the goal sideways."""
        if self.rng.random() < 0.5:
            return []
        side = float(self.rng.uniform(-0.08, 0.08))
        height = float(self.rng.uniform(0.17, 0.24))

        def via() -> Waypoint:
            g = goal_fn()
            mid = (self.pos + g) / 2
            d = g[:2] - self.pos[:2]
            perp = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-9)
            mid[:2] += side * perp
            mid[2] = height
            return Waypoint(mid, rot_fn(), grip)

        return [via]

    def _obj(self, i: int = 0) -> tuple[np.ndarray, float, tuple[float, float, float]]:
        pos, quat = self.scene.object_pose(i)
        o = self.layout.objects[i]
        return pos, _yaw_of(quat), catalog.shape_half_extents(o.shape, o.size)

    # ------------------------------------------------------------------ plans
    def _plan_pnp(self) -> list[Callable[[], Waypoint]]:
        rng = self.rng
        app = float(rng.uniform(0.07, 0.12))
        carry = CARRY_Z + float(rng.uniform(-0.02, 0.03))
        _, yaw0, half = self._obj(0)
        yaw = grasp_yaw(self.layout.objects[0].shape, yaw0, rng)
        rot = gripper_rotation(yaw)
        # Open only as wide as the object needs: the fingers then sweep less of the neighbourhood.
        width = half[1] if self.layout.objects[0].shape != "cube" else math.hypot(half[0], half[1])
        g_open = float(np.clip(1.0 - (width + float(rng.uniform(0.018, 0.026))) / sm.FINGER_TRAVEL, 0.0, 0.5))
        state: dict = {}

        def above() -> Waypoint:
            p, _, h = self._obj(0)
            return Waypoint(np.array([p[0], p[1], p[2] + h[2] + app]) + self._n(0.003), rot, g_open)

        def descend() -> Waypoint:
            p, _, h = self._obj(0)
            z = max(p[2], MIN_TCP_Z) + float(rng.uniform(-0.004, 0.004))
            return Waypoint(
                np.array([p[0], p[1], z]) + self._n(0.002) * [1, 1, 0], rot, g_open, speed=0.6, settle=0.006
            )

        def close() -> Waypoint:
            return Waypoint(self.pos.copy(), rot, 1.0, hold=int(rng.integers(3, 5)))

        def lift() -> Waypoint:
            p, _, _ = self._obj(0)
            state["offset"] = p[2] - self.scene.gripper_pos()[2]
            return Waypoint(np.array([self.pos[0], self.pos[1], carry]), rot, 1.0, speed=0.8)

        def over() -> Waypoint:
            c = self.scene.container_pos(0)
            return Waypoint(np.array([c[0], c[1], carry]) + self._n(0.006) * [1, 1, 0], rot, 1.0)

        def lower() -> Waypoint:
            c = self.scene.container_pos(0)
            kind = self.layout.containers[0].kind
            top = c[2] + catalog.CONTAINERS[kind]["height"]
            z = top + half[2] + float(rng.uniform(0.012, 0.025)) - state.get("offset", 0.0)
            return Waypoint(
                np.array([self.pos[0], self.pos[1], max(z, MIN_TCP_Z)]), rot, 1.0, speed=0.7, settle=0.01
            )

        def release() -> Waypoint:
            return Waypoint(self.pos.copy(), rot, 0.0, hold=int(rng.integers(2, 4)))

        def retreat() -> Waypoint:
            return Waypoint(self.pos + np.array([0, 0, float(rng.uniform(0.06, 0.1))]), rot, 0.0)

        return [
            *self._via(lambda: above().pos, g_open, lambda: rot),
            above,
            descend,
            close,
            lift,
            *self._via(lambda: over().pos, 1.0, lambda: rot),
            over,
            lower,
            release,
            retreat,
        ]

    def _plan_poke(self) -> list[Callable[[], Waypoint]]:
        rng = self.rng
        rot = gripper_rotation(float(rng.uniform(-0.6, 0.6)))
        app = float(rng.uniform(0.06, 0.1))

        def above() -> Waypoint:
            p, _, h = self._obj(0)
            return Waypoint(np.array([p[0], p[1], p[2] + h[2] + app]) + self._n(0.002), rot, 1.0)

        def press() -> Waypoint:
            p, _, h = self._obj(0)
            z = p[2] + h[2] + sm.FINGER_HALF[2] - float(rng.uniform(0.004, 0.008))
            return Waypoint(np.array([p[0], p[1], z]), rot, 1.0, hold=2, speed=0.5)

        def retreat() -> Waypoint:
            return Waypoint(self.pos + np.array([0, 0, 0.08]), rot, 1.0)

        return [*self._via(lambda: above().pos, 1.0, lambda: rot), above, press, retreat]

    def _plan_pour(self) -> list[Callable[[], Waypoint]]:
        rng = self.rng
        cup0 = self.scene.container_pos(0)
        bowl0 = self.scene.container_pos(1)
        u = (bowl0 - cup0)[:2]
        u = u / (np.linalg.norm(u) + 1e-9)
        yaw = math.atan2(-u[1], -u[0]) + float(rng.normal(0, 0.1))
        rot = gripper_rotation(yaw)
        tilt = float(rng.uniform(2.0, 2.3))
        cup_h = catalog.CONTAINERS["cup"]["height"]
        bowl_h = catalog.CONTAINERS["bowl"]["height"]
        carry = CARRY_Z + 0.02 + float(rng.uniform(0.0, 0.03))

        def above() -> Waypoint:
            c = self.scene.container_pos(0)
            return Waypoint(np.array([c[0], c[1], c[2] + cup_h + 0.09]) + self._n(0.002), rot, 0.0)

        def descend() -> Waypoint:
            c = self.scene.container_pos(0)
            z = c[2] + cup_h - 0.004 + float(rng.uniform(-0.002, 0.002))  # palm well above the rim
            return Waypoint(np.array([c[0], c[1], z]), rot, 0.0, speed=0.6, settle=0.006)

        def close() -> Waypoint:
            return Waypoint(self.pos.copy(), rot, 1.0, hold=int(rng.integers(3, 5)))

        def lift() -> Waypoint:
            return Waypoint(np.array([self.pos[0], self.pos[1], carry]), rot, 1.0, speed=0.6)

        def over() -> Waypoint:
            b = self.scene.container_pos(1)
            cur = self.scene.container_pos(0)
            d = b[:2] - cur[:2]
            d = d / (np.linalg.norm(d) + 1e-9)
            xy = b[:2] - d * float(rng.uniform(0.03, 0.045))
            return Waypoint(np.array([xy[0], xy[1], carry]), rot, 1.0, speed=0.7)

        def lower() -> Waypoint:  # close above the rim, so the balls do not bounce out
            z = bowl_h + cup_h - 0.004 + float(rng.uniform(0.012, 0.022))
            return Waypoint(np.array([self.pos[0], self.pos[1], z]), rot, 1.0, speed=0.6)

        def pour() -> Waypoint:
            b = self.scene.container_pos(1)
            cur = self.scene.gripper_pos()
            d = b[:2] - cur[:2]
            y = math.atan2(-d[1], -d[0])
            return Waypoint(
                self.pos.copy(), gripper_rotation(y, tilt), 1.0, hold=int(rng.integers(8, 11)), speed=0.3
            )

        def back() -> Waypoint:
            return Waypoint(self.pos + np.array([0, 0, 0.03]), rot, 1.0, speed=0.5)

        return [above, descend, close, lift, over, lower, pour, back]

    def _plan_drawer(self) -> list[Callable[[], Waypoint]]:
        rng = self.rng
        rot = gripper_rotation(float(rng.normal(0, 0.05)))
        hx = sm.HANDLE_HALF[0]
        z_off = 0.012 + float(rng.uniform(-0.002, 0.003))  # fingertips hang below the bar
        front_x = self.layout.drawer.xy[0]

        if self.task.goal == "open":

            def above() -> Waypoint:
                h = self.scene.drawer_handle_pos()
                gx = h[0] - hx - sm.HANDLE_STAND / 2
                return Waypoint(np.array([gx, h[1], h[2] + 0.1]) + self._n(0.002), rot, 1.0)

            def descend() -> Waypoint:
                h = self.scene.drawer_handle_pos()
                gx = h[0] - hx - sm.HANDLE_STAND / 2 + float(rng.uniform(-0.002, 0.002))
                return Waypoint(np.array([gx, h[1], h[2] + z_off]), rot, 1.0, speed=0.6, settle=0.006)

            def pull() -> Waypoint:
                dist = (
                    sm.HANDLE_STAND / 2
                    - sm.FINGER_HALF[0]
                    + sm.DRAWER_TRAVEL * float(rng.uniform(0.88, 0.95))
                )
                return Waypoint(self.pos + np.array([dist, 0, 0]), rot, 1.0, speed=0.6, hold=1)

            def retreat() -> Waypoint:
                return Waypoint(self.pos + np.array([0.0, 0, 0.1]), rot, 1.0)

            return [*self._via(lambda: above().pos, 1.0, lambda: rot), above, descend, pull, retreat]

        bar_closed_x = front_x + sm.HANDLE_STAND + 2 * hx

        def above() -> Waypoint:
            h = self.scene.drawer_handle_pos()
            x = h[0] + hx + sm.FINGER_HALF[0] + 0.025
            return Waypoint(np.array([x, h[1], h[2] + 0.1]) + self._n(0.002), rot, 1.0)

        def descend() -> Waypoint:
            h = self.scene.drawer_handle_pos()
            x = h[0] + hx + sm.FINGER_HALF[0] + 0.02
            return Waypoint(np.array([x, h[1], h[2] + z_off - 0.004]), rot, 1.0, speed=0.6, settle=0.008)

        def push() -> Waypoint:
            x = bar_closed_x + sm.FINGER_HALF[0] - float(rng.uniform(0.004, 0.008))
            return Waypoint(np.array([x, self.pos[1], self.pos[2]]), rot, 1.0, speed=0.6, hold=1)

        def retreat() -> Waypoint:
            return Waypoint(self.pos + np.array([0.04, 0, 0.08]), rot, 1.0)

        return [*self._via(lambda: above().pos, 1.0, lambda: rot), above, descend, push, retreat]


def make_expert(scene: TabletopScene, task: Task, layout: Layout, seed: int) -> Expert:
    return Expert(scene, task, layout, seed)

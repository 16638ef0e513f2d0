"""A tabletop scene that is re-dressed, not recompiled: fast enough to render 100k varied images.

One MJCF model (scene_model.py) is compiled per TabletopScene; ``place`` writes each scene's sizes,
colors and poses into it and parks unused slots below the table (gravity compensated, no contacts,
in a geom group that renders switch off).

Public API::

    scene = TabletopScene(image_size=96, embodiment="default")
    scene.place([ObjectSpec("red", "cube", "medium", (0.05, -0.1), 0.3), ...],
                containers=[ContainerSpec("bowl", "gray", (-0.05, 0.12))],
                drawer=DrawerSpec((-0.15, 0.2), opening=0.0), balls_in_cup=0,
                gripper_pos=(0, 0, 0.25))
    rgb = scene.render("primary")                  # uint8 (H, W, 3); also "wrist" or a CameraPose
    rgb, seg = scene.render("primary", segmentation=True)
        # seg: int32 (H, W), index into the placed objects list, -1 elsewhere (containers, table...)
    scene.object_pose(i) -> (pos (3,), quat (4,));  scene.container_pos(j); scene.gripper_pose10()
    scene.finger_opening() -> metres per finger; scene.drawer_opening() -> [0, 1]
    scene.camera_id("primary" | "wrist") -> MuJoCo camera id; scene.set_embodiment("default" | "alt")
    scene.set_gripper_target(pos, rotmat, grip)   # mocap target and finger command (1 = closed)
    scene.step(n)                                  # n physics substeps, returns a warning string or ""

``place`` needs no rng: layouts are sampled by the caller (layouts.py), which keeps one job here.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
from dataclasses import dataclass

import mujoco
import numpy as np

from otter_exp.envs import catalog
from otter_exp.envs import scene_model as sm
from otter_exp.envs.catalog import ContainerSpec, DrawerSpec, ObjectSpec
from otter_exp.geometry import matrix_to_quat, quat_to_matrix

# Every GL call of this process (renderer creation, rendering, releasing a context) holds this lock.
# Why: Mesa's software renderer (swrast, what MUJOCO_GL=egl gives without a GPU) segfaulted now and then
# when the evaluator's env-pool threads rendered at once (in sweeps, and once in the test suite); the
# physics steps stay parallel. Reentrant: a render may create its renderer. It cost the evaluator's pool
# ~15% of its rate here (benchmarks/bench_rollout.py, variant pool_unlocked); OTTER_GL_LOCK=0 turns it off
# for a hardware GL driver that renders from several threads safely.
GL_LOCK = threading.RLock() if os.environ.get("OTTER_GL_LOCK", "1") != "0" else contextlib.nullcontext()


@dataclass(frozen=True)
class CameraPose:
    """A free camera orbiting ``lookat`` (MuJoCo's mjvCamera conventions, angles in degrees)."""

    lookat: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distance: float = 0.8
    azimuth: float = 180.0
    elevation: float = -40.0


CAMERAS = ("primary", "wrist")

# What a render reads from MjData in this world (bodies, geoms, sites, cameras, lights; no tendons,
# flexes or skins, contacts not drawn): a frame restored from copies of these arrays renders the same
# pixels as the live data did (tests/envs/test_scene.py), so a collector can render an attempt only
# once it knows the attempt is kept (data/expert_rollout.py).
DRAW_FIELDS = ("qpos", "xpos", "xquat", "xmat", "xipos", "ximat", "geom_xpos", "geom_xmat", "site_xpos",
               "site_xmat", "cam_xpos", "cam_xmat", "light_xpos", "light_xdir", "mocap_pos", "mocap_quat")


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


class TabletopScene:
    """Owns one compiled model, its data and renderers; every placement reuses them."""

    def __init__(self, image_size: int = 96, embodiment: str = "default"):
        self.image_size = int(image_size)
        self.model = sm.compile_model()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._scratch: mujoco.MjData | None = None  # where render(snapshot=) restores a frame
        self._vopt = mujoco.MjvOption()
        self._vopt.geomgroup[sm.HIDDEN_GROUP] = 0
        self._bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
        self._gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
        self.set_embodiment(embodiment)
        self._cam_wrist = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "wrist")
        # Slot tables: body id, free-joint qpos/qvel address, geom ids, per pool.
        self._obj_slots = {
            s: [self._slot(sm.slot_name(s, i)) for i in range(sm.SLOTS_PER_SHAPE)] for s in catalog.SHAPES
        }
        self._cont_slots = {
            k: [self._slot(sm.container_name(k, i)) for i in range(sm.SLOTS_PER_CONTAINER)]
            for k in catalog.CONTAINERS
        }
        self._ball_slots = [self._slot(f"ball_{i}") for i in range(sm.NUM_BALLS)]
        self._cabinet = self._slot("cabinet")
        self._drawer_q = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "drawer_slide")]
        self._gripper_body = self._bid("gripper")
        self._gripper_q = m.jnt_qposadr[m.body_jntadr[self._gripper_body]]
        self._gripper_v = m.jnt_dofadr[m.body_jntadr[self._gripper_body]]
        self._finger_q = [
            m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"finger_{s}_slide")]
            for s in ("left", "right")
        ]
        self._geom_contype = m.geom_contype.copy()
        self._geom_conaff = m.geom_conaffinity.copy()
        self._geom_group = m.geom_group.copy()
        self.gripper_geoms = {self._gid(n) for n in ("palm", "wrist", "finger_left", "finger_right")}
        self.finger_geoms = (self._gid("finger_left"), self._gid("finger_right"))
        self.objects: list[ObjectSpec] = []
        self.containers: list[ContainerSpec] = []
        self.drawer: DrawerSpec | None = None
        self.object_slots: list[dict] = []  # slot of each placed object
        self.container_slots: list[dict] = []
        self.ball_slots: list[dict] = []
        self._geom_to_object = np.full(m.ngeom, -1, dtype=np.int32)
        self.place([])

    def set_embodiment(self, embodiment: str) -> None:
        """Switch the primary camera placement ("default", or "alt": the second embodiment)."""
        if embodiment not in sm.PRIMARY_PLACEMENTS:
            known = ", ".join(sorted(sm.PRIMARY_PLACEMENTS))
            raise KeyError(f"unknown embodiment {embodiment!r}; known embodiments: {known}")
        name = "primary" if embodiment == "default" else f"primary_{embodiment}"
        self._cam_primary = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        self.embodiment = embodiment

    def camera_id(self, camera: str) -> int:
        """MuJoCo camera id of "primary" (the current embodiment's placement) or "wrist"."""
        if camera == "primary":
            return self._cam_primary
        if camera == "wrist":
            return self._cam_wrist
        raise KeyError(f"unknown camera {camera!r}; known cameras: {', '.join(CAMERAS)}")

    # ------------------------------------------------------------------ slots
    def _slot(self, body_name: str) -> dict:
        m = self.model
        b = self._bid(body_name)
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
        if body_name == "cabinet":
            geoms += [g for g in range(m.ngeom) if m.geom_bodyid[g] == self._bid("drawer")]
        j = m.body_jntadr[b]
        free = j >= 0 and m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
        return {
            "body": b,
            "geoms": geoms,
            "qadr": int(m.jnt_qposadr[j]) if free else -1,
            "vadr": int(m.jnt_dofadr[j]) if free else -1,
            "park": m.body_pos[b].copy(),
        }

    def _set_visible(self, slot: dict, visible: bool) -> None:
        m = self.model
        for g in slot["geoms"]:
            m.geom_contype[g] = self._geom_contype[g] if visible else 0
            m.geom_conaffinity[g] = self._geom_conaff[g] if visible else 0
            m.geom_group[g] = self._geom_group[g] if visible else sm.HIDDEN_GROUP
        m.body_gravcomp[slot["body"]] = 0.0 if visible else 1.0

    def _set_body_pose(self, slot: dict, pos, quat) -> None:
        if slot["qadr"] >= 0:
            q, v = slot["qadr"], slot["vadr"]
            self.data.qpos[q : q + 3] = pos
            self.data.qpos[q + 3 : q + 7] = quat
            self.data.qvel[v : v + 6] = 0.0
        else:
            self.model.body_pos[slot["body"]] = pos
            self.model.body_quat[slot["body"]] = quat

    def _park(self, slot: dict) -> None:
        self._set_visible(slot, False)
        self._set_body_pose(slot, slot["park"], (1.0, 0.0, 0.0, 0.0))

    # ------------------------------------------------------------------ placement
    def place(
        self,
        objects: list[ObjectSpec],
        containers: list[ContainerSpec] = (),
        drawer: DrawerSpec | None = None,
        balls_in_cup: int = 0,
        gripper_pos=sm.HOME_POS,
        gripper_yaw: float = 0.0,
    ) -> None:
        """Dress the model for one scene and reset the physics state (velocities zero, fingers open).

        ``balls_in_cup`` balls are dropped into every cup of ``containers``. Raises ValueError when
        a pool is too small; overlap checking is the layout sampler's job.
        """
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        counts: dict[str, int] = {}
        for o in objects:
            counts[o.shape] = counts.get(o.shape, 0) + 1
            if counts[o.shape] > sm.SLOTS_PER_SHAPE:
                raise ValueError(f"a scene holds at most {sm.SLOTS_PER_SHAPE} objects of shape {o.shape!r}")
        ccounts: dict[str, int] = {}
        for c in containers:
            ccounts[c.kind] = ccounts.get(c.kind, 0) + 1
            if ccounts[c.kind] > sm.SLOTS_PER_CONTAINER:
                raise ValueError(f"a scene holds at most {sm.SLOTS_PER_CONTAINER} of container {c.kind!r}")
        if balls_in_cup and not any(c.kind == "cup" for c in containers):
            raise ValueError("balls_in_cup needs a cup among the containers")
        if not 0 <= balls_in_cup <= sm.BALLS_PER_CUP:
            raise ValueError(f"balls_in_cup must be in [0, {sm.BALLS_PER_CUP}]")
        for pool in (*self._obj_slots.values(), *self._cont_slots.values(), self._ball_slots):
            for slot in pool:
                self._park(slot)
        self._park(self._cabinet)
        self._geom_to_object[:] = -1

        self.objects, self.object_slots = list(objects), []
        used: dict[str, int] = {}
        for idx, o in enumerate(objects):
            slot = self._obj_slots[o.shape][used.get(o.shape, 0)]
            used[o.shape] = used.get(o.shape, 0) + 1
            self._dress_object(slot, o)
            self._geom_to_object[slot["geoms"]] = idx
            self.object_slots.append(slot)

        self.containers, self.container_slots = list(containers), []
        cused: dict[str, int] = {}
        for c in containers:
            slot = self._cont_slots[c.kind][cused.get(c.kind, 0)]
            cused[c.kind] = cused.get(c.kind, 0) + 1
            self._set_visible(slot, True)
            rgba = {**catalog.COLORS, **catalog.CONTAINER_COLORS}[c.color]
            for g in slot["geoms"]:
                m.geom_rgba[g] = rgba
            self._set_body_pose(slot, (c.xy[0], c.xy[1], 0.0), (1.0, 0.0, 0.0, 0.0))
            self.container_slots.append(slot)

        self.ball_slots, self.ball_cup = [], []  # ball_cup: index into containers of each ball's cup
        cups = [i for i, c in enumerate(containers) if c.kind == "cup"]
        for j, cup in enumerate(cups if balls_in_cup else []):
            cx, cy = containers[cup].xy
            for i in range(balls_in_cup):
                slot = self._ball_slots[j * sm.BALLS_PER_CUP + i]
                self._set_visible(slot, True)
                a = 2 * math.pi * i / max(balls_in_cup - 1, 1)
                r = 0.0 if i == 0 else 0.011
                z = 0.012 + (0.0 if i == 0 else 0.004)
                self._set_body_pose(slot, (cx + r * math.cos(a), cy + r * math.sin(a), z), (1, 0, 0, 0))
                self.ball_slots.append(slot)
                self.ball_cup.append(cup)

        self.drawer = drawer
        if drawer is not None:
            self._set_visible(self._cabinet, True)
            # Front face at drawer.xy: the cabinet origin sits half a depth behind it.
            self._set_body_pose(
                self._cabinet, (drawer.xy[0] - sm.CABINET_HALF[0], drawer.xy[1], 0.0), (1, 0, 0, 0)
            )
            d.qpos[self._drawer_q] = drawer.opening * sm.DRAWER_TRAVEL

        pos = np.asarray(gripper_pos, dtype=float)
        rot = gripper_rotation(gripper_yaw)
        quat = matrix_to_quat(rot)
        g = self._gripper_q
        d.qpos[g : g + 3] = pos
        d.qpos[g + 3 : g + 7] = quat
        d.mocap_pos[0] = pos
        d.mocap_quat[0] = quat
        for q in self._finger_q:
            d.qpos[q] = sm.FINGER_TRAVEL
        d.ctrl[:] = sm.FINGER_TRAVEL
        mujoco.mj_forward(m, d)

    def _dress_object(self, slot: dict, o: ObjectSpec) -> None:
        m = self.model
        self._set_visible(slot, True)
        g = slot["geoms"][0]
        s = catalog.size_value(o.size)
        mult = catalog.SHAPES[o.shape]["size"]
        size = np.zeros(3)
        size[: len(mult)] = [k * s for k in mult]
        m.geom_size[g] = size
        half = np.asarray(catalog.shape_half_extents(o.shape, o.size))
        m.geom_rbound[g] = float(np.linalg.norm(half))
        m.geom_aabb[g] = np.concatenate([np.zeros(3), half])
        m.geom_rgba[g] = catalog.COLORS[o.color]
        self._set_body_pose(slot, (o.xy[0], o.xy[1], o.z + half[2] + 1e-4), yaw_quat(o.yaw))

    # ------------------------------------------------------------------ control and physics
    def set_gripper_target(self, pos, rot, grip: float) -> None:
        """Mocap target pose (world position (3,), rotation (3, 3)) and finger command in [0, 1]."""
        self.data.mocap_pos[0] = pos
        self.data.mocap_quat[0] = matrix_to_quat(rot)
        self.data.ctrl[:] = (1.0 - float(np.clip(grip, 0.0, 1.0))) * sm.FINGER_TRAVEL

    def step(self, n: int) -> str:
        """n physics substeps. Returns "" or the reason the physics is no longer trustworthy."""
        m, d = self.model, self.data
        before = [int(d.warning[i].number) for i in range(len(d.warning))]
        mujoco.mj_step(m, d, nstep=n)
        for i, w in enumerate(d.warning):
            if int(w.number) > before[i]:
                return f"mujoco warning {mujoco.mjtWarning(i).name}"
        if not np.isfinite(d.qpos).all() or not np.isfinite(d.qvel).all():
            return "physics diverged (non-finite state)"
        return ""

    # ------------------------------------------------------------------ state accessors
    def object_pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(pos (3,), quat (4,) w-first) of the i-th placed object."""
        b = self.object_slots[i]["body"]
        return self.data.xpos[b].copy(), self.data.xquat[b].copy()

    def object_positions(self) -> np.ndarray:
        """(N, 3) positions of the placed objects."""
        return np.array([self.data.xpos[s["body"]] for s in self.object_slots]).reshape(-1, 3)

    def container_pos(self, j: int) -> np.ndarray:
        return self.data.xpos[self.container_slots[j]["body"]].copy()

    def container_rot(self, j: int) -> np.ndarray:
        return self.data.xmat[self.container_slots[j]["body"]].reshape(3, 3).copy()

    def ball_positions(self) -> np.ndarray:
        return np.array([self.data.xpos[s["body"]] for s in self.ball_slots]).reshape(-1, 3)

    def gripper_pos(self) -> np.ndarray:
        return self.data.xpos[self._gripper_body].copy()

    def gripper_rot(self) -> np.ndarray:
        return self.data.xmat[self._gripper_body].reshape(3, 3).copy()

    def finger_opening(self) -> float:
        """Mean opening per finger in metres (0 closed, FINGER_TRAVEL open)."""
        return float(np.mean([self.data.qpos[q] for q in self._finger_q]))

    def gripper_closure(self) -> float:
        """Proprio gripper value in [0, 1]: 0 fully open, 1 fully closed."""
        return float(np.clip(1.0 - self.finger_opening() / sm.FINGER_TRAVEL, 0.0, 1.0))

    def gripper_pose10(self) -> np.ndarray:
        """(10,) float32 proprio: ee xyz, first two rows of R, gripper closure."""
        r = self.gripper_rot()
        return np.concatenate([self.gripper_pos(), r[:2].reshape(6), [self.gripper_closure()]]).astype(
            np.float32
        )

    def drawer_opening(self) -> float:
        return float(self.data.qpos[self._drawer_q] / sm.DRAWER_TRAVEL)

    def drawer_handle_pos(self) -> np.ndarray:
        return self.data.geom_xpos[self._gid("handle")].copy()

    def contacts_with(self, geoms_a: set[int], geoms_b: set[int]) -> bool:
        """Whether any active contact joins a geom of geoms_a with one of geoms_b."""
        d = self.data
        for k in range(d.ncon):
            g1, g2 = int(d.contact.geom1[k]), int(d.contact.geom2[k])
            if (g1 in geoms_a and g2 in geoms_b) or (g2 in geoms_a and g1 in geoms_b):
                return True
        return False

    # ------------------------------------------------------------------ rendering
    def snapshot(self) -> dict[str, np.ndarray]:
        """Copies of the arrays a render of the current state reads (DRAW_FIELDS), ~20 us: what
        ``render(..., snapshot=)`` draws later, as long as the scene is not placed anew in between."""
        return {k: getattr(self.data, k).copy() for k in DRAW_FIELDS}

    def _draw_data(self, snapshot: dict[str, np.ndarray] | None):
        if snapshot is None:
            return self.data
        if self._scratch is None:
            self._scratch = mujoco.MjData(self.model)
        for k, v in snapshot.items():
            getattr(self._scratch, k)[...] = v
        return self._scratch

    def _renderer(self, h: int, w: int) -> mujoco.Renderer:
        key = (h, w)
        if key not in self._renderers:
            with GL_LOCK:
                self._renderers[key] = mujoco.Renderer(self.model, h, w)
        return self._renderers[key]

    def render(self, camera="primary", size: int | tuple[int, int] | None = None, segmentation: bool = False,
               snapshot: dict[str, np.ndarray] | None = None):
        """uint8 (H, W, 3) image from a named camera or a CameraPose; with segmentation also an
        int32 (H, W) map of placed-object indices (-1 for anything else). ``snapshot``: draw the state
        ``snapshot()`` copied instead of the current one. One thread renders at a time (GL_LOCK)."""
        with GL_LOCK:
            return self._render(camera, size, segmentation, self._draw_data(snapshot))

    def _render(self, camera, size, segmentation, data):
        size = self.image_size if size is None else size
        h, w = (size, size) if isinstance(size, int) else size
        r = self._renderer(h, w)
        if isinstance(camera, CameraPose):
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = camera.lookat
            cam.distance, cam.azimuth, cam.elevation = camera.distance, camera.azimuth, camera.elevation
        elif camera == "primary":
            cam = self._cam_primary
        elif camera == "wrist":
            cam = self._cam_wrist
        else:
            raise KeyError(f"unknown camera {camera!r}; known cameras: {', '.join(CAMERAS)} or a CameraPose")
        r.update_scene(data, camera=cam, scene_option=self._vopt)
        rgb = r.render().copy()
        if not segmentation:
            return rgb
        r.enable_segmentation_rendering()
        try:
            r.update_scene(data, camera=cam, scene_option=self._vopt)
            ids = r.render()
        finally:
            r.disable_segmentation_rendering()
        geom_ids, types = ids[..., 0], ids[..., 1]
        seg = np.full((h, w), -1, dtype=np.int32)
        is_geom = (types == int(mujoco.mjtObj.mjOBJ_GEOM)) & (geom_ids >= 0)
        seg[is_geom] = self._geom_to_object[geom_ids[is_geom]]
        return rgb, seg

    def close(self) -> None:
        with GL_LOCK:
            for r in self._renderers.values():
                r.close()
            self._renderers.clear()


def gripper_rotation(yaw: float = 0.0, tilt: float = 0.0) -> np.ndarray:
    """World rotation of the gripper pointing down, turned by yaw about world z, then tilted by
    ``tilt`` about its own y axis, the finger axis (pouring: a held cup's mouth swings towards
    world direction Rz(yaw) (-1, 0, 0)). (3, 3)."""
    down = np.diag([1.0, -1.0, -1.0])
    cz, sz = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    ct, st = math.cos(tilt), math.sin(tilt)
    ry = np.array([[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]])
    return rz @ down @ ry


__all__ = ["TabletopScene", "CameraPose", "CAMERAS", "gripper_rotation", "quat_to_matrix", "yaw_quat"]

"""Per-episode layouts: which distractors, what sizes, where everything stands.

A layout is a pure function of (task, seed), so an evaluator that fixes the seed gets the same
scene on any machine. Placement is rejection sampling on footprint circles; a draw that cannot be
placed is redrawn (other distractor count and sizes), and after ``MAX_DRAWS`` the sampler raises
with the reason.

Index conventions the scorers and experts rely on: ``objects[0]`` is the task's target (the drawer's
``extra`` object for drawer tasks that name one), ``containers[0]`` the target place (for pour:
``containers[0]`` the cup to pour from, ``containers[1]`` the bowl).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from otter_exp.envs import catalog
from otter_exp.envs import scene_model as sm
from otter_exp.envs.catalog import ContainerSpec, DrawerSpec, ObjectSpec
from otter_exp.envs.tasks import Task

# Where objects may stand (table xy, metres) and the gripper's clearance around each.
WORKSPACE = ((-0.17, 0.17), (-0.24, 0.24))
CONTAINER_SPACE = ((-0.22, 0.2), (-0.3, 0.3))  # containers may reach further out
CLEARANCE = 0.025
MAX_TRIES = 200
MAX_DRAWS = 50


@dataclass(frozen=True)
class Layout:
    objects: tuple[ObjectSpec, ...]
    containers: tuple[ContainerSpec, ...] = ()
    drawer: DrawerSpec | None = None
    balls_in_cup: int = 0
    gripper_pos: tuple[float, float, float] = sm.HOME_POS
    gripper_yaw: float = 0.0
    has_target_object: bool = True  # False for drawer tasks without an extra object

    def place_into(self, scene) -> None:
        scene.place(
            list(self.objects),
            containers=list(self.containers),
            drawer=self.drawer,
            balls_in_cup=self.balls_in_cup,
            gripper_pos=self.gripper_pos,
            gripper_yaw=self.gripper_yaw,
        )


class LayoutError(ValueError):
    """A task whose scenes cannot be placed (e.g. too many objects for the workspace)."""


def footprint(obj: ObjectSpec) -> float:
    hx, hy, _ = catalog.shape_half_extents(obj.shape, obj.size)
    return math.hypot(hx, hy)


def _drawer_box(d: DrawerSpec) -> tuple[float, float, float, float]:
    """xmin, xmax, ymin, ymax the cabinet, its pulled-out drawer and the gripper's path occupy."""
    x0, y0 = d.xy
    return (x0 - 2 * sm.CABINET_HALF[0] - 0.01, x0 + sm.DRAWER_TRAVEL + 0.10, y0 - 0.15, y0 + 0.15)


class _Placer:
    def __init__(self, rng: np.random.Generator, box: tuple | None = None):
        self.rng = rng
        self.circles: list[tuple[float, float, float]] = []
        self.box = box

    def free(self, x: float, y: float, r: float) -> bool:
        if self.box is not None:
            x0, x1, y0, y1 = self.box
            if x0 - r < x < x1 + r and y0 - r < y < y1 + r:
                return False
        return all(math.hypot(x - cx, y - cy) > r + cr for cx, cy, cr in self.circles)

    def sample(self, r: float, region=WORKSPACE) -> tuple[float, float]:
        (x0, x1), (y0, y1) = region
        for _ in range(MAX_TRIES):
            x, y = self.rng.uniform(x0 + r, x1 - r), self.rng.uniform(y0 + r, y1 - r)
            if self.free(x, y, r):
                self.circles.append((x, y, r))
                return (float(x), float(y))
        raise LayoutError(f"no free spot of radius {r:.3f} m after {MAX_TRIES} tries")


def _distractors(task: Task, rng: np.random.Generator, n: int) -> list[tuple[str, str]]:
    pool = list(task.distractors)
    if task.target is not None:
        pool = [p for p in pool if p != task.target]
    if len(pool) < n:
        raise LayoutError(f"task {task.name!r} has {len(pool)} distractors in its pool; {n} requested")
    idx = rng.choice(len(pool), size=n, replace=False)
    return [pool[i] for i in idx]


def _obj(rng, task: Task, color: str, shape: str, xy=(0.0, 0.0), z=0.0) -> ObjectSpec:
    return ObjectSpec(color, shape, str(rng.choice(task.sizes)), xy, float(rng.uniform(-math.pi, math.pi)), z)


def _draw(task: Task, rng: np.random.Generator) -> Layout:
    lo, hi = task.num_distractors
    n = int(rng.integers(lo, hi + 1))
    gripper = (
        float(rng.uniform(-0.05, 0.05)),
        float(rng.uniform(-0.05, 0.05)),
        float(rng.uniform(0.22, 0.28)),
    )
    gyaw = float(rng.uniform(-0.3, 0.3))
    objects: list[ObjectSpec] = []
    containers: list[ContainerSpec] = []
    drawer = None
    balls = 0
    has_target = True

    if task.primitive == "drawer":
        opening = 0.0 if task.goal == "open" else float(rng.uniform(0.75, 1.0))
        drawer = DrawerSpec((float(rng.uniform(-0.06, 0.02)), float(rng.uniform(-0.14, 0.14))), opening)
        placer = _Placer(rng, box=_drawer_box(drawer))
        if task.extra is not None:
            color, shape, where = task.extra
            fx, fy = drawer.xy
            if where == "on_top":
                xy, z = (fx - sm.CABINET_HALF[0], fy), 2 * sm.CABINET_HALF[2]
            else:  # on the drawer floor, wherever the drawer currently is
                xy = (fx - sm.DRAWER_HALF[0] + opening * sm.DRAWER_TRAVEL, fy)
                z = 0.012 + 0.002 + 0.008
            o = ObjectSpec(color, shape, "small", xy, float(rng.uniform(-math.pi, math.pi)), z)
            objects.append(o)
        else:
            has_target = False
        # Distractors go beside or in front of the cabinet: the free part of the workspace.
        region = ((-0.25, 0.2), (-0.3, 0.3))
        for c, s in _distractors(task, rng, n):
            o = _obj(rng, task, c, s)
            objects.append(_at(o, placer.sample(footprint(o) + CLEARANCE, region)))
        return Layout(tuple(objects), (), drawer, 0, gripper, gyaw, has_target)

    placer = _Placer(rng)
    if task.primitive == "pour":
        cup_r = catalog.CONTAINERS["cup"]["radius"]
        bowl_r = catalog.CONTAINERS["bowl"]["radius"]
        containers.append(ContainerSpec("cup", task.target[0], placer.sample(cup_r + 0.035, CONTAINER_SPACE)))
        containers.append(ContainerSpec("bowl", task.place[0], placer.sample(bowl_r + 0.01, CONTAINER_SPACE)))
        extra = [p for p in task.place_distractors]
        pick = extra[int(rng.integers(len(extra)))]
        r = catalog.CONTAINERS[pick[1]]["radius"] + (0.035 if pick[1] == "cup" else 0.01)
        containers.append(ContainerSpec(pick[1], pick[0], placer.sample(r, CONTAINER_SPACE)))
        balls = sm.BALLS_PER_CUP
        n = min(n, 2)  # the cups and bowls already fill much of the table
    else:
        if task.primitive == "pnp":
            kind = task.place[1]
            r = catalog.CONTAINERS[kind]["radius"] + 0.01
            containers.append(ContainerSpec(kind, task.place[0], placer.sample(r, CONTAINER_SPACE)))
            pick = task.place_distractors[int(rng.integers(len(task.place_distractors)))]
            r = catalog.CONTAINERS[pick[1]]["radius"] + 0.01
            containers.append(ContainerSpec(pick[1], pick[0], placer.sample(r, CONTAINER_SPACE)))
        t = _obj(rng, task, *task.target)
        objects.append(_at(t, placer.sample(footprint(t) + CLEARANCE)))
    for k, (c, s) in enumerate(_distractors(task, rng, n)):
        o = _obj(rng, task, c, s)
        try:
            objects.append(_at(o, placer.sample(footprint(o) + CLEARANCE)))
        except LayoutError:
            if k < task.num_distractors[0]:
                raise
            break  # a crowded table: keep the distractors placed so far (at least the minimum)
    _check_pools(objects, containers)
    return Layout(tuple(objects), tuple(containers), drawer, balls, gripper, gyaw, True)


def _at(o: ObjectSpec, xy) -> ObjectSpec:
    return ObjectSpec(o.color, o.shape, o.size, xy, o.yaw, o.z)


def _check_pools(objects, containers) -> None:
    for shape in {o.shape for o in objects}:
        if sum(o.shape == shape for o in objects) > sm.SLOTS_PER_SHAPE:
            raise LayoutError(f"more than {sm.SLOTS_PER_SHAPE} objects of shape {shape!r}")
    for kind in {c.kind for c in containers}:
        if sum(c.kind == kind for c in containers) > sm.SLOTS_PER_CONTAINER:
            raise LayoutError(f"more than {sm.SLOTS_PER_CONTAINER} containers of kind {kind!r}")


def sample_layout(task: Task, seed: int) -> Layout:
    """The layout of ``task`` for ``seed``: deterministic, redrawn until it can be placed."""
    rng = np.random.default_rng([int(seed), 7919])
    reasons = []
    for _ in range(MAX_DRAWS):
        try:
            return _draw(task, rng)
        except LayoutError as e:
            reasons.append(str(e))
    raise LayoutError(
        f"task {task.name!r}, seed {seed}: no placeable layout in {MAX_DRAWS} draws ({reasons[-1]})"
    )

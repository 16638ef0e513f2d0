"""What a corpus image shows, drawn from (seed, split, index) alone: the objects and their layout, the
camera, and the twin that differs from it in one object's shape or color.

Why apart from rendering (``corpus.py``): which color-shape combinations each split may show (the
held-out ones never in training, the robot-unseen ones everywhere) is the corpus's design, and tests
and metrics read it without rendering anything.
"""

from __future__ import annotations

import math

import numpy as np

from otter_exp.envs import catalog

# Color-shape combinations never rendered in the training corpus: they measure composition.
PRETRAIN_HELD_OUT: tuple[tuple[str, str], ...] = (
    ("orange", "cylinder"),
    ("cyan", "sphere"),
    ("white", "block"),
    ("green", "ellipsoid"),
    ("pink", "capsule"),
)
SPLITS = ("train", "point", "probe")
WORK_X, WORK_Y = (-0.2, 0.2), (-0.26, 0.26)  # object placement area on the table (m)
CONDITIONS = ("none", "color", "shape")  # point split: what a distractor shares with the target
# The world's bowls and plates take the object colours too (envs.tasks: target and distractor containers
# in the container colours and the seen object colours), so the training split's containers do: an
# encoder that never saw a red plate selects it for "the red cube" (0/26 train episodes succeeded with
# a container of the target's colour on the table; docs/encoder.md, "Containers of object colours").
CONTAINER_HUES = tuple(catalog.CONTAINER_COLORS) + tuple(catalog.COLORS)
P_CONTAINERS = (0.4, 0.35, 0.25)  # train split: 0, 1 or 2 containers (the world shows two)
P_OBJECT_HUE = 0.4  # a train container takes the colour of an object in view: the hard negative


def robot_seen(color: str, shape: str, split: catalog.Split = catalog.DEFAULT_SPLIT) -> bool:
    """An object the robot data can contain (the world's own rule, ``Split.is_seen``)."""
    return split.is_seen(color, shape)


def _footprint(shape: str, size: str) -> float:
    """Radius (m) that bounds the object in any yaw, used for non-overlapping layouts."""
    hx, hy, _ = catalog.shape_half_extents(shape, size)
    return math.hypot(hx, hy)


def _allowed_combos(split: str) -> list[tuple[str, str]]:
    combos = [(c, s) for c in catalog.COLORS for s in catalog.SHAPES]
    if split == "train":
        combos = [cs for cs in combos if cs not in PRETRAIN_HELD_OUT]
    return combos


class Sampler:
    """Draws layouts and cameras from one per-scene rng."""

    def __init__(self, rng: np.random.Generator, split: str):
        self.rng = rng
        self.combos = _allowed_combos(split)

    def combo(self, color: str | None = None, shape: str | None = None, avoid=()) -> tuple[str, str]:
        pool = [
            (c, s)
            for c, s in self.combos
            if (color is None or c == color) and (shape is None or s == shape) and (c, s) not in avoid
        ]
        if not pool:
            pool = [cs for cs in self.combos if cs not in avoid]
        return pool[int(self.rng.integers(len(pool)))]

    def size(self) -> str:
        return str(self.rng.choice(list(catalog.SIZES)))

    def positions(self, radii: list[float], taken: list[tuple[float, float, float]]) -> list | None:
        """Non-overlapping xy for each radius, avoiding ``taken`` (x, y, r); None if it fails."""
        out, placed = [], list(taken)
        for r in radii:
            for _ in range(60):
                x, y = self.rng.uniform(*WORK_X), self.rng.uniform(*WORK_Y)
                if all(math.hypot(x - px, y - py) > r + pr + 0.008 for px, py, pr in placed):
                    break
            else:
                return None
            placed.append((x, y, r))
            out.append((x, y))
        return out


def _draw_objects(
    sp: Sampler, n: int, first: tuple[str, str] | None = None, condition: str | None = None
) -> list[tuple[str, str, str]]:
    """(color, shape, size) for n objects. A second object often shares the first's color or shape:
    distractors that force a caption to be read in full."""
    rng = sp.rng
    c0, s0 = first or sp.combo()
    objs = [(c0, s0)]
    if condition is None and n >= 2:
        condition = str(rng.choice(["color", "shape", "none"], p=[0.3, 0.3, 0.4]))
    if n >= 2 and condition == "color":
        objs.append(sp.combo(color=c0, avoid=[(c0, s0)]))
    elif n >= 2 and condition == "shape":
        objs.append(sp.combo(shape=s0, avoid=[(c0, s0)]))
    while len(objs) < n:
        # Keep the target unique: no other object with its exact color and shape.
        objs.append(sp.combo(avoid=[(c0, s0)]))
    return [(c, s, sp.size()) for c, s in objs]


def _train_containers(rng: np.random.Generator, sp: Sampler, objs: list, taken: list) -> list[dict]:
    """0-2 bowls / plates in any of the world's container hues, often an object's own colour; each is
    appended to ``taken`` (x, y, r) so the objects avoid it."""
    out: list[dict] = []
    for _ in range(int(rng.choice(len(P_CONTAINERS), p=P_CONTAINERS))):
        kind = str(rng.choice(list(catalog.CONTAINERS)))
        if rng.random() < P_OBJECT_HUE:
            color = objs[int(rng.integers(len(objs)))][0]
        else:
            color = str(rng.choice(list(CONTAINER_HUES)))
        if any(c["kind"] == kind and c["color"] == color for c in out):
            continue  # two alike containers would share one caption
        r = catalog.CONTAINERS[kind]["radius"]
        xy = sp.positions([r], taken)
        if xy:
            out.append({"kind": kind, "color": color, "xy": xy[0]})
            taken.append((*xy[0], r))
    return out


def draw_layout(rng: np.random.Generator, split: str, index: int) -> dict:
    """A scene plan: objects with xy/yaw, containers, drawer, gripper. Pure data, no rendering."""
    sp = Sampler(rng, split)
    if split == "probe":
        c, s = sp.combo()
        objs = [(c, s, sp.size())]
        condition = "none"
    elif split == "point":
        condition = CONDITIONS[index % len(CONDITIONS)]
        n = int(rng.integers(3, 5))
        objs = _draw_objects(sp, n, condition=condition)
    else:
        condition = None
        n = int(rng.choice([1, 2, 3, 4, 5], p=[0.05, 0.2, 0.3, 0.3, 0.15]))
        objs = _draw_objects(sp, n)
    taken: list[tuple[float, float, float]] = []
    containers, drawer = [], None
    if split == "train":
        containers = _train_containers(rng, sp, objs, taken)
    if split != "probe":
        if split == "point" and rng.random() < 0.45:  # the pointing set keeps its version-2 draws
            kind = str(rng.choice(list(catalog.CONTAINERS)))
            ccolor = str(rng.choice(list(catalog.CONTAINER_COLORS)))
            r = catalog.CONTAINERS[kind]["radius"]
            xy = sp.positions([r], [])
            if xy:
                containers.append({"kind": kind, "color": ccolor, "xy": xy[0]})
                taken.append((*xy[0], r))
        if rng.random() < 0.2:
            y = float(rng.choice([-0.3, 0.3]))
            drawer = {"xy": (-0.3, y), "opening": float(rng.uniform(0, 1))}
            taken.append((-0.3 - 0.09, y, 0.16))
    xys = sp.positions([_footprint(s, z) for _, s, z in objs], taken)
    if xys is None and split == "train":  # crowded: fewer objects first, keeping the containers
        objs = objs[:2]
        xys = sp.positions([_footprint(s, z) for _, s, z in objs], taken)
    if xys is None:  # crowded: retry with fewer objects and nothing else
        objs, containers, drawer = objs[:2], [], None
        xys = sp.positions([_footprint(s, z) for _, s, z in objs], [])
    objects = [
        {"color": c, "shape": s, "size": z, "xy": xy, "yaw": float(rng.uniform(0, math.pi))}
        for (c, s, z), xy in zip(objs, xys)
    ]
    gripper = (float(rng.uniform(-0.15, 0.15)), float(rng.uniform(-0.2, 0.2)), float(rng.uniform(0.15, 0.35)))
    return {
        "objects": objects,
        "containers": containers,
        "drawer": drawer,
        "gripper": gripper,
        "gripper_yaw": float(rng.uniform(-math.pi, math.pi)),
        "condition": condition,
    }


def draw_camera(rng: np.random.Generator, split: str, layout: dict) -> dict:
    """Camera kind and parameters. Train mixes primary, orbit, close (wrist-like) and wrist views."""
    if split == "probe":
        kind = str(rng.choice(["orbit", "close"], p=[0.6, 0.4]))
    elif split == "point":
        kind = str(rng.choice(["primary", "orbit"], p=[0.4, 0.6]))
    else:
        kind = str(rng.choice(["primary", "orbit", "close", "wrist"], p=[0.2, 0.4, 0.25, 0.15]))
    objs = layout["objects"]
    if kind == "primary":
        return {"kind": kind}
    if kind == "wrist":
        o = objs[int(rng.integers(len(objs)))]
        pos = (
            o["xy"][0] + rng.uniform(-0.04, 0.04),
            o["xy"][1] + rng.uniform(-0.04, 0.04),
            rng.uniform(0.1, 0.28),
        )
        return {"kind": kind, "gripper": tuple(float(v) for v in pos)}
    if kind == "orbit":
        if split == "probe":
            o = objs[0]
            lookat = (o["xy"][0], o["xy"][1], 0.0)
            dist = rng.uniform(0.25, 0.6)
        else:
            lookat = (rng.uniform(-0.08, 0.08), rng.uniform(-0.1, 0.1), 0.0)
            dist = rng.uniform(0.35, 0.8) if split == "train" else rng.uniform(0.4, 0.7)
        return {
            "kind": kind,
            "lookat": tuple(float(v) for v in lookat),
            "distance": float(dist),
            "azimuth": float(rng.uniform(110, 250)),
            "elevation": float(rng.uniform(-75, -25)),
        }
    o = objs[int(rng.integers(len(objs)))] if split != "probe" else objs[0]
    return {
        "kind": "close",
        "lookat": (float(o["xy"][0]), float(o["xy"][1]), 0.01),
        "distance": float(rng.uniform(0.14, 0.3)),
        "azimuth": float(rng.uniform(0, 360)),
        "elevation": float(rng.uniform(-89, -45)),
    }


def twin_of(layout: dict, rng: np.random.Generator, split: str) -> tuple[dict, int]:
    """The same layout with one object's shape and/or color changed (index of that object)."""
    sp = Sampler(rng, split)
    objs = [dict(o) for o in layout["objects"]]
    i = int(rng.integers(len(objs)))
    o = objs[i]
    mode = rng.choice(["shape", "color", "both"], p=[0.5, 0.35, 0.15])
    taken = {(x["color"], x["shape"]) for x in objs}
    if mode == "shape":
        c, s = sp.combo(color=o["color"], avoid=taken)
    elif mode == "color":
        c, s = sp.combo(shape=o["shape"], avoid=taken)
    else:
        c, s = sp.combo(avoid=taken)
    o["color"], o["shape"] = c, s
    # A bigger footprint could touch a neighbour; shrink to small if so.
    for j, other in enumerate(objs):
        if j != i and math.dist(o["xy"], other["xy"]) < _footprint(s, o["size"]) + _footprint(
            other["shape"], other["size"]
        ):
            o["size"] = "small"
    return {**layout, "objects": objs}, i


# ---------------------------------------------------------------- projection (containers, drawer)

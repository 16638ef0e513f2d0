"""Render the captioned pretraining corpus from the world's TabletopScene.

    python -m otter_exp.pretrain.corpus --out data_cache/pretrain/train --split train --n 100000
    python -m otter_exp.pretrain.corpus --out data_cache/pretrain/point --split point --n 1500 --seed 1
    python -m otter_exp.pretrain.corpus --out data_cache/pretrain/probe --split probe --n 540 --seed 2

Why this way: the encoder must see the whole catalog (robot-unseen colors and shapes included), in
the views a robot has (the primary camera, wrist-like close views) and others, so that alignment
comes from breadth, as for CLIP. Scenes are rendered in pairs that differ in one object's shape or
color ("twins"): a caption naming that object is a hard negative for the other image.

Layout on disk (all under ``--out``): ``images.npy`` uint8 (N, H, W, 3) and ``seg.npy`` int8 (N, H, W)
as .npy memmaps (codes: placed-object index 0..4, container ``CONTAINER_SEG + j``, drawer cabinet
``DRAWER_SEG``, gripper ``GRIPPER_SEG``, -1 elsewhere: table, walls, floor), ``scenes.jsonl`` (one
record per image, see captions.py) and ``meta.json`` (arguments, split, render throughput). Every
image's content depends only on (seed, split, index), not on the number of workers.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import time
from pathlib import Path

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
# Segmentation codes beyond the object indices. Why: the dense objective (pretrain/dense.py) needs
# to know which patches show a container, the drawer or the gripper, not only the objects.
CONTAINER_SEG, DRAWER_SEG, GRIPPER_SEG = 10, 20, 30
CORPUS_VERSION = 2  # 2: containers, drawer and gripper segmented; older corpora are rendered again
MIN_ENTITY_PX = 6  # a container / drawer with fewer visible pixels counts as not in view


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


def _cap_shapes(objs: list[tuple[str, str, str]]) -> bool:
    from otter_exp.envs import scene_model as sm

    counts: dict[str, int] = {}
    for _, s, _ in objs:
        counts[s] = counts.get(s, 0) + 1
    return max(counts.values()) <= sm.SLOTS_PER_SHAPE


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
    if split != "probe":
        if rng.random() < 0.45:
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
    if xys is None:  # crowded: retry with fewer objects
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
def _camera_frame(scene, cam: dict):
    """(position (3,), right (3,), up (3,), forward (3,), fovy degrees) of the rendered camera."""
    m, d = scene.model, scene.data
    if cam["kind"] in ("primary", "wrist"):
        cid = scene._cam_primary if cam["kind"] == "primary" else scene._cam_wrist
        rot = d.cam_xmat[cid].reshape(3, 3)
        return d.cam_xpos[cid].copy(), rot[:, 0], rot[:, 1], -rot[:, 2], float(m.cam_fovy[cid])
    az, el = math.radians(cam["azimuth"]), math.radians(cam["elevation"])
    fwd = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    pos = np.asarray(cam["lookat"]) - cam["distance"] * fwd
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return pos, right, up, fwd, float(m.vis.global_.fovy)


def project(scene, cam: dict, point, size: int) -> tuple[float, float, bool]:
    """Pixel (u, v) of a world point and whether it lies in front of the camera and inside the image."""
    pos, right, up, fwd, fovy = _camera_frame(scene, cam)
    rel = np.asarray(point, dtype=float) - pos
    z = float(rel @ fwd)
    if z <= 1e-6:
        return -1.0, -1.0, False
    f = (size / 2) / math.tan(math.radians(fovy) / 2)
    u = size / 2 + f * float(rel @ right) / z
    v = size / 2 - f * float(rel @ up) / z
    return u, v, (0 <= u < size and 0 <= v < size)


# ---------------------------------------------------------------- rendering
def _render(scene, layout: dict, cam: dict, size: int) -> tuple[np.ndarray, np.ndarray, dict]:
    from otter_exp.envs.catalog import ContainerSpec, DrawerSpec, ObjectSpec
    from otter_exp.envs.scene import CameraPose

    objs = [
        ObjectSpec(o["color"], o["shape"], o["size"], tuple(o["xy"]), o["yaw"]) for o in layout["objects"]
    ]
    conts = [ContainerSpec(c["kind"], c["color"], tuple(c["xy"])) for c in layout["containers"]]
    drawer = (
        DrawerSpec(tuple(layout["drawer"]["xy"]), layout["drawer"]["opening"]) if layout["drawer"] else None
    )
    gripper = cam.get("gripper", layout["gripper"])
    scene.place(objs, containers=conts, drawer=drawer, gripper_pos=gripper, gripper_yaw=layout["gripper_yaw"])
    if cam["kind"] in ("primary", "wrist"):
        camera = cam["kind"]
    else:
        camera = CameraPose(tuple(cam["lookat"]), cam["distance"], cam["azimuth"], cam["elevation"])
    _label_fixtures(scene)
    rgb, seg = scene.render(camera, size=size, segmentation=True)  # (H, W, 3) uint8, (H, W) int32
    ys, xs = np.mgrid[0:size, 0:size]
    objects = []
    for i, o in enumerate(layout["objects"]):
        mask = seg == i
        px = int(mask.sum())
        cx = float(xs[mask].mean()) if px else -1.0
        cy = float(ys[mask].mean()) if px else -1.0
        objects.append(
            {
                "color": o["color"],
                "shape": o["shape"],
                "size": o["size"],
                "px": px,
                "cx": round(cx, 2),
                "cy": round(cy, 2),
            }
        )
    containers = []
    for j, c in enumerate(layout["containers"]):
        px, cx, cy = _region(seg, CONTAINER_SEG + j)
        rec_c = {"kind": c["kind"], "color": c["color"], "visible": px >= MIN_ENTITY_PX}
        containers.append({**rec_c, "px": px, "cx": cx, "cy": cy})
    drawer_rec = None
    if layout["drawer"]:
        px, cx, cy = _region(seg, DRAWER_SEG)
        drawer_rec = {
            "visible": px >= MIN_ENTITY_PX,
            "opening": round(layout["drawer"]["opening"], 3),
            "px": px,
            "cx": cx,
            "cy": cy,
        }
    gpx, gcx, gcy = _region(seg, GRIPPER_SEG)
    cam_rec = {k: (list(v) if isinstance(v, tuple) else v) for k, v in cam.items()}
    rec = {
        "objects": objects,
        "containers": containers,
        "drawer": drawer_rec,
        "gripper": {"px": gpx, "cx": gcx, "cy": gcy},
        "camera": cam_rec,
        "condition": layout["condition"],
    }
    return rgb, seg.astype(np.int8), rec


def _label_fixtures(scene) -> None:
    """Give the placed containers, the drawer cabinet and the gripper their own segmentation codes.

    Why here and not in the world: the robot env needs object indices only; the corpus labels the
    rest through the scene's geom -> index table, which ``place`` resets for every scene."""
    table = scene._geom_to_object  # (ngeom,) int32, -1 where no object
    for j, slot in enumerate(scene.container_slots):
        table[slot["geoms"]] = CONTAINER_SEG + j
    if scene.drawer is not None:
        table[scene._cabinet["geoms"]] = DRAWER_SEG
    table[sorted(scene.gripper_geoms)] = GRIPPER_SEG


def _region(seg: np.ndarray, code: int) -> tuple[int, float, float]:
    """(visible pixels, centroid x, centroid y) of one segmentation code; (0, -1, -1) if absent."""
    ys, xs = np.nonzero(seg == code)
    if not len(xs):
        return 0, -1.0, -1.0
    return int(len(xs)), round(float(xs.mean()), 2), round(float(ys.mean()), 2)


def _point_ok(rec: dict) -> bool:
    """Point split: the target (object 0) and its distractor (object 1) are both visible."""
    px = [o["px"] for o in rec["objects"]]
    return px[0] >= 12 and (rec["condition"] == "none" or px[1] >= 12)


def scene_group(seed: int, split: str, group: int, twins: bool) -> list[tuple[dict, dict]]:
    """The (layout, camera) plans of one group: a scene and, for train, its twin."""
    rng = np.random.default_rng([seed, SPLITS.index(split), group])
    layout = draw_layout(rng, split, group)
    cams = [draw_camera(rng, split, layout) for _ in range(12)]  # extra draws for the point split
    plans = [(layout, cams)]
    if twins:
        twin, changed = twin_of(layout, rng, split)
        twin = {**twin, "changed": changed}
        plans = [({**layout, "changed": changed}, cams), (twin, cams)]
    return plans


class _Worker:
    scene = None


def _init_worker(size: int) -> None:
    import otter_exp  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
    from otter_exp.envs.scene import TabletopScene

    _Worker.scene = TabletopScene(image_size=size)


def _render_groups(args: tuple) -> list[tuple[int, dict]]:
    out_dir, seed, split, size, twins, groups = args
    images = np.load(Path(out_dir) / "images.npy", mmap_mode="r+")
    segs = np.load(Path(out_dir) / "seg.npy", mmap_mode="r+")
    per = 2 if twins else 1
    recs = []
    for g in groups:
        plans = scene_group(seed, split, g, twins)
        # All images of a group share the first camera that shows what the split needs.
        for ci in range(len(plans[0][1])):
            rendered = [_render(_Worker.scene, lay, cams[ci], size) for lay, cams in plans]
            if split != "point" or _point_ok(rendered[0][2]) or ci == len(plans[0][1]) - 1:
                break
        for k, (rgb, seg, rec) in enumerate(rendered):
            idx = g * per + k
            images[idx], segs[idx] = rgb, seg
            rec.update(
                {
                    "i": idx,
                    "group": g,
                    "twin": (g * per + 1 - k) if twins else -1,
                    "changed": plans[k][0].get("changed", -1),
                }
            )
            recs.append((idx, rec))
    images.flush()
    segs.flush()
    return recs


def generate(
    out: str | Path,
    n: int,
    split: str = "train",
    seed: int = 0,
    size: int = 96,
    workers: int = 1,
    chunk: int = 250,
    progress: bool = True,
) -> dict:
    """Render ``n`` images into ``out``; returns the meta dict (also written to meta.json)."""
    from tqdm import tqdm

    if split not in SPLITS:
        raise ValueError(f"split {split!r} is not one of {', '.join(SPLITS)}")
    twins = split == "train"
    if n < 2 or (twins and n % 2):
        raise ValueError(f"n={n}: need n >= 2, and even for the train split (scenes come in twin pairs)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    np.lib.format.open_memmap(out / "images.npy", mode="w+", dtype=np.uint8, shape=(n, size, size, 3))
    np.lib.format.open_memmap(out / "seg.npy", mode="w+", dtype=np.int8, shape=(n, size, size))
    n_groups = n // 2 if twins else n
    jobs = [
        (str(out), seed, split, size, twins, list(range(a, min(a + chunk, n_groups))))
        for a in range(0, n_groups, chunk)
    ]
    records: list[dict | None] = [None] * n
    t0 = time.time()
    bar = tqdm(total=n, desc=f"render {split}", unit="img", disable=not progress)
    if workers <= 1:
        _init_worker(size)
        results = map(_render_groups, jobs)
    else:
        pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(size,))
        results = pool.imap(_render_groups, jobs)
    for recs in results:
        for idx, rec in recs:
            records[idx] = rec
        bar.update(len(recs))
    bar.close()
    if workers > 1:
        pool.close()
        pool.join()
    elapsed = time.time() - t0
    with open(out / "scenes.jsonl", "w") as f:
        for rec in records:
            f.write(json.dumps(rec) + "\n")
    meta = {
        "split": split,
        "n": n,
        "seed": seed,
        "image_size": size,
        "twins": twins,
        "workers": workers,
        "held_out_combos": [list(c) for c in PRETRAIN_HELD_OUT] if split == "train" else [],
        "world_hash": world_hash(),
        "corpus_version": CORPUS_VERSION,
        "seg_codes": {
            "object": "0..4",
            "container": CONTAINER_SEG,
            "drawer": DRAWER_SEG,
            "gripper": GRIPPER_SEG,
        },
        "render_seconds": round(elapsed, 1),
        "images_per_second": round(n / elapsed, 1),
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    return meta


def world_hash() -> str:
    """Hash of the world's scene sources: renders made under another hash look different."""
    from otter_exp.envs import scene, scene_model
    from otter_exp.runtime.integrity import sources_hash

    return sources_hash([mod.__file__ for mod in (scene, scene_model, catalog)], 16, names=False)


def load_records(path: str | Path) -> list[dict]:
    with open(Path(path) / "scenes.jsonl") as f:
        return [json.loads(line) for line in f]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--split", default="train", choices=SPLITS)
    p.add_argument("--n", type=int, default=100_000, help="images")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=int, default=96, help="image side in pixels")
    p.add_argument("--workers", type=int, default=1, help="render processes")
    a = p.parse_args(argv)
    meta = generate(a.out, a.n, a.split, a.seed, a.size, a.workers)
    print(json.dumps(meta))


if __name__ == "__main__":
    main()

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
from otter_exp.pretrain.scenes import PRETRAIN_HELD_OUT, SPLITS, draw_camera, draw_layout, twin_of

# Segmentation codes beyond the object indices. Why: the dense objective (pretrain/dense.py) needs
# to know which patches show a container, the drawer or the gripper, not only the objects.
CONTAINER_SEG, DRAWER_SEG, GRIPPER_SEG = 10, 20, 30
# 2: containers, drawer and gripper segmented; 3: the training split's 0-2 containers take the world's
# container hues, object colours included (scenes.CONTAINER_HUES). Older corpora are rendered again.
CORPUS_VERSION = 3
DENSE_MIN_VERSION = 2  # the first version whose segmentation the dense objective can read
MIN_ENTITY_PX = 6  # a container / drawer with fewer visible pixels counts as not in view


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
    from otter_exp.projection import pinhole_project

    uv, front = pinhole_project(*_camera_frame(scene, cam), point, size)
    if not front[0]:
        return -1.0, -1.0, False
    u, v = float(uv[0, 0]), float(uv[0, 1])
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
    label_fixtures(scene)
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


def label_fixtures(scene) -> None:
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
    bar = tqdm(total=n, desc=f"render {split}", unit="img",
               disable=None if progress else True)  # None: a bar only on a terminal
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

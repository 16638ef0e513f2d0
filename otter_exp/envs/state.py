"""Privileged task state: what an oracle policy sees instead of images (``ablation=oracle_state``).

The oracle row tells perception failures from control failures: it gets exactly the facts the images
would have to reveal, and goes through the same transformer and head as OTTER. Pick and place is the
only primitive whose state is defined; every other primitive's vector is all zeros, and a run that
would feed such a vector to the oracle is refused up front (``check_oracle_suites``).

Vector layout, float32 (STATE_DIM,) = (19,):

    0:3    target object's position (world xyz, metres; live, so it follows the object when carried)
    3:6    its axis-aligned half extents (catalog.shape_half_extents)
    6:8    sin, cos of its yaw folded by the shape's symmetry (cube: pi/2, block and ellipsoid: pi;
           round shapes: no yaw, (0, 1)). Folded exactly as the expert chooses its grasp yaw
           (envs/experts.py grasp_yaw), so the feature decides the grasp the demos show.
    8:11   target container's position (world xyz)
    11:13  its radius and height (catalog.CONTAINERS)
    13:16  the target object's position in the gripper frame, R_ee^T (p_obj - p_ee)
    16:19  the target container's position in the gripper frame
The last two repeat facts of the first ones where the actions live: an action is a delta in the
gripper frame, so these are what the first chunk actions are made of. Why: without them the policy
has to subtract two separately normalised inputs to millimetre precision; measured with the 13 world
features only (default config), 20/20 and 18/20 train successes over seeds 0 and 1, the two failures
closing 1.7 and 2.5 cm off the cube (unseen 8/14, 7/14); with them 20/20 and 20/20 train, 10/14 and
12/14 unseen, the first grasp 0.3 cm from the object on average instead of 0.6-0.8 cm
(results/main_job, docs/diagnosis.md).
"""

from __future__ import annotations

import math

import numpy as np

from otter_exp import geometry
from otter_exp.envs import catalog

STATE_DIM = 19
STATE_PRIMITIVES = ("pnp",)  # primitives whose privileged state the vector expresses
STATE_NAMES = (
    "obj_x", "obj_y", "obj_z", "obj_hx", "obj_hy", "obj_hz", "obj_sin_yaw", "obj_cos_yaw",
    "place_x", "place_y", "place_z", "place_radius", "place_height",
    "obj_ee_x", "obj_ee_y", "obj_ee_z", "place_ee_x", "place_ee_y", "place_ee_z",
)


def symmetry_period(shape: str) -> float | None:
    """Yaw period under which the shape looks the same from above; None for round shapes."""
    geom = catalog.SHAPES[catalog.check_name(shape, catalog.SHAPES, "shape")]["geom"]
    if shape == "cube":
        return math.pi / 2
    if geom in ("box", "ellipsoid"):
        return math.pi
    return None


def folded_yaw(shape: str, yaw: float) -> float:
    """yaw folded into [-period/2, period/2) of the shape's symmetry (0 for round shapes)."""
    period = symmetry_period(shape)
    if period is None:
        return 0.0
    return (yaw + period / 2) % period - period / 2


def yaw_of_quat(quat: np.ndarray) -> float:
    m = geometry.quat_to_matrix(np.asarray(quat, dtype=float))
    return math.atan2(m[1, 0], m[0, 0])


def privileged_state(scene, layout, primitive: str) -> np.ndarray:
    """(STATE_DIM,) float32 of the current scene (zeros for primitives outside STATE_PRIMITIVES)."""
    out = np.zeros(STATE_DIM, np.float32)
    if primitive not in STATE_PRIMITIVES or not layout.objects or not layout.containers:
        return out
    obj = layout.objects[0]
    pos, quat = scene.object_pose(0)
    yaw = folded_yaw(obj.shape, yaw_of_quat(quat))
    kind = layout.containers[0].kind
    out[0:3] = pos
    out[3:6] = catalog.shape_half_extents(obj.shape, obj.size)
    out[6:8] = (math.sin(yaw), math.cos(yaw))
    out[8:11] = scene.container_pos(0)
    out[11:13] = (catalog.CONTAINERS[kind]["radius"], catalog.CONTAINERS[kind]["height"])
    ee, rot = scene.gripper_pos(), scene.gripper_rot()  # (3,), (3, 3) world from gripper
    out[13:16] = rot.T @ (pos - ee)
    out[16:19] = rot.T @ (out[8:11] - ee)
    if not np.isfinite(out).all():  # diverged physics: keep the width, show nothing
        out[:] = 0.0
    return out


def check_oracle_suites(suites: dict[str, list[str]]) -> None:
    """Refuse suites with a primitive the state vector cannot express. suites: setting -> suite names."""
    from otter_exp.envs.tasks import get_suite

    for setting, names in suites.items():
        for name in names:
            bad = sorted({t.primitive for t in get_suite(name).tasks} - set(STATE_PRIMITIVES))
            if bad:
                raise ValueError(
                    f"ablation=oracle_state: {setting} names suite {name!r} with primitive(s) {bad}; the "
                    f"privileged state is defined for {', '.join(STATE_PRIMITIVES)} only"
                )

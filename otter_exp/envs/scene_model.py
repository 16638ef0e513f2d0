"""The one MJCF model behind every tabletop scene, built with dm_control.mjcf.

Compiling MJCF costs tens of milliseconds, so it happens once per process: the model holds a pool of
object slots per catalog shape, a pool of each container kind, a few pour balls and one drawer
cabinet. A scene is then set by writing sizes, colors and poses into the compiled model (see
scene.py); unused slots are parked below the table, invisible and collision-free.

Frames: the table top is z = 0, x points towards the primary camera, the drawer front faces +x.
The gripper body's frame is the tool centre point between the finger pads; its z axis is the
approach direction (down at the home pose), its fingers slide along its y axis.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
from dataclasses import dataclass

import numpy as np


def _load_triton_before_gl() -> None:
    """Import triton (if installed) before dm_control loads the GL libraries.

    Mesa's software renderer brings its own LLVM; when triton is imported after it (tensordict and
    torchrl import it lazily) the process segfaults in triton's LLVM initialisation. Measured: this
    import costs ~0.9 s once per process.
    """
    if importlib.util.find_spec("triton") is not None:
        importlib.import_module("triton")


_load_triton_before_gl()

from dm_control import mjcf  # noqa: E402  (must follow the triton import above)

from otter_exp.envs import catalog  # noqa: E402

# Pool sizes: the most objects of one shape / containers of one kind a scene may hold.
SLOTS_PER_SHAPE = 5
SLOTS_PER_CONTAINER = 2
NUM_BALLS = 10
BALLS_PER_CUP = 5
BALL_RADIUS = 0.0075

TABLE_HALF = (0.45, 0.45, 0.02)
FINGER_TRAVEL = 0.045  # max opening per finger (m): full jaw opening 9 cm
GRIP_KP, GRIP_FORCE = 500.0, 10.0  # finger position servo gain (N/m) and force limit (N)
FINGER_HALF = (0.009, 0.005, 0.028)  # finger pad box half sizes (x, y thickness, z length)
PALM_Z = -0.040  # palm centre along the approach axis (negative = behind the tool centre point)
HOME_POS = (0.0, 0.0, 0.25)
HOME_QUAT = (0.0, 1.0, 0.0, 0.0)  # pi about x: approach axis points down

HIDDEN_GROUP = 5  # geom group of parked slots; renders switch it off
PARK_Z = -1.0  # parked slots float here (gravity compensated, no contacts)

# Drawer cabinet dimensions (half sizes).
CABINET_HALF = (0.09, 0.11, 0.07)
DRAWER_HALF = (0.08, 0.095, 0.045)
DRAWER_TRAVEL = 0.12
HANDLE_HALF = (0.008, 0.04, 0.008)
HANDLE_STAND = 0.045  # gap between the drawer front and its handle bar (closed fingers hook into it)
HANDLE_Z = 0.02  # bar height above the drawer body's centre

TIMESTEP = 0.004


@dataclass(frozen=True)
class CameraPlacement:
    """A fixed camera's world position and look-at point."""

    pos: tuple[float, float, float]
    lookat: tuple[float, float, float]
    fovy: float = 50.0


# Primary (third-person) camera placements: "default" for robot data, "alt" is the second
# embodiment of the pretraining mixture.
PRIMARY_PLACEMENTS: dict[str, CameraPlacement] = {
    "default": CameraPlacement(pos=(0.48, 0.0, 0.5), lookat=(-0.04, 0.0, 0.0), fovy=48.0),
    "alt": CameraPlacement(pos=(0.36, -0.4, 0.46), lookat=(-0.04, 0.02, 0.0), fovy=48.0),
}


def look_at_xyaxes(pos, lookat, up=(0.0, 0.0, 1.0)) -> tuple[float, ...]:
    """MJCF xyaxes of a camera at pos looking at lookat (MuJoCo cameras look along -z)."""
    pos, lookat, up = (np.asarray(v, dtype=float) for v in (pos, lookat, up))
    fwd = lookat - pos
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return tuple(np.concatenate([x, y]).round(6).tolist())


def slot_name(shape: str, i: int) -> str:
    return f"obj_{shape}_{i}"


def container_name(kind: str, i: int) -> str:
    return f"{kind}_{i}"


def _ring(body, radius: float, height: float, thickness: float, n: int, rgba, prefix: str, z0: float):
    """n wall boxes on a circle: a container's side wall, as convex pieces MuJoCo collides well."""
    half_len = radius * math.tan(math.pi / n) + thickness * 0.5
    for k in range(n):
        a = 2 * math.pi * k / n
        body.add(
            "geom",
            name=f"{prefix}_w{k}",
            type="box",
            size=[thickness / 2, half_len, height / 2],
            pos=[radius * math.cos(a), radius * math.sin(a), z0 + height / 2],
            euler=[0, 0, a],
            rgba=rgba,
        )


def _add_gripper(root: mjcf.RootElement) -> None:
    wb = root.worldbody
    wb.add("body", name="gripper_mocap", mocap="true", pos=HOME_POS, quat=HOME_QUAT)
    g = wb.add("body", name="gripper", pos=HOME_POS, quat=HOME_QUAT, gravcomp=1)
    g.add("freejoint", name="gripper_free")
    g.add("inertial", pos=[0, 0, PALM_Z], mass=0.6, diaginertia=[0.002, 0.002, 0.002])
    dark = [0.2, 0.2, 0.22, 1]
    g.add("geom", name="palm", type="box", size=[0.02, 0.058, 0.012], pos=[0, 0, PALM_Z], rgba=dark)
    g.add("geom", name="wrist", type="cylinder", size=[0.018, 0.03], pos=[0, 0, PALM_Z - 0.04], rgba=dark)
    finger_z = PALM_Z + 0.012 + FINGER_HALF[2]  # pads hang from the palm; the tool centre is mid-pad
    for side, sign in (("left", 1.0), ("right", -1.0)):
        f = g.add("body", name=f"finger_{side}", pos=[0, 0, 0], gravcomp=1)
        f.add(
            "joint",
            name=f"finger_{side}_slide",
            type="slide",
            axis=[0, sign, 0],
            range=[0, FINGER_TRAVEL],
            damping=25.0,  # damped: fingers must not tunnel through thin walls
            armature=0.01,
        )
        f.add(
            "geom",
            name=f"finger_{side}",
            type="box",
            size=list(FINGER_HALF),
            pos=[0, sign * FINGER_HALF[1], finger_z],
            rgba=[0.75, 0.75, 0.78, 1],
            friction=[1.5, 0.02, 0.002],
            condim=4,
            mass=0.15,
            solref=[0.008, 1],  # stiff pads: a squeezed wall must not be pushed through
        )
        root.actuator.add(
            "position",
            name=f"finger_{side}_act",
            joint=f"finger_{side}_slide",
            kp=GRIP_KP,
            ctrlrange=[0, FINGER_TRAVEL],
            forcerange=[-GRIP_FORCE, GRIP_FORCE],
            forcelimited="true",
        )
    # Wrist camera: behind the palm, looking along the approach axis and a little forward.
    cam_pos = (-0.075, 0.0, PALM_Z - 0.045)
    g.add(
        "camera",
        name="wrist",
        pos=cam_pos,
        xyaxes=look_at_xyaxes(cam_pos, (0.0, 0.0, 0.06), up=(-1, 0, 0)),
        fovy=75,
    )
    root.equality.add("weld", name="gripper_weld", body1="gripper_mocap", body2="gripper", solref=[0.01, 1])


def _add_objects(root: mjcf.RootElement) -> None:
    """Object slots: one free body per (shape, slot), compiled at the largest catalog size."""
    big = max(catalog.SIZES.values())
    k = 0
    for shape, info in catalog.SHAPES.items():
        size = [m * big for m in info["size"]]
        for i in range(SLOTS_PER_SHAPE):
            name = slot_name(shape, i)
            b = root.worldbody.add("body", name=name, pos=[2.0 + 0.2 * k, 0, PARK_Z])
            b.add("freejoint", name=f"{name}_free")
            b.add(
                "geom",
                name=f"{name}_geom",
                type=info["geom"],
                size=size,
                mass=0.05,
                friction=[1.0, 0.01, 0.001],
                condim=4,
                rgba=[1, 1, 1, 1],
            )
            k += 1


def _add_containers(root: mjcf.RootElement) -> None:
    """Bowls and plates are static bodies (moved through model.body_pos); cups are free, for pouring."""
    k = 0
    for kind, dims in catalog.CONTAINERS.items():
        r, h = dims["radius"], dims["height"]
        for i in range(SLOTS_PER_CONTAINER):
            name = container_name(kind, i)
            b = root.worldbody.add("body", name=name, pos=[-2.0 - 0.3 * k, 0, PARK_Z])
            k += 1
            if kind == "cup":
                b.add("freejoint", name=f"{name}_free")
                b.add("inertial", pos=[0, 0, h * 0.35], mass=0.08, diaginertia=[1e-4, 1e-4, 6e-5])
            base_h = 0.004 if kind != "plate" else h
            # Static containers' bases reach into the table: a falling ball cannot slip beneath them.
            below = 0.0 if kind == "cup" else 0.012
            b.add(
                "geom",
                name=f"{name}_base",
                type="cylinder",
                size=[r, (base_h + below) / 2],
                pos=[0, 0, (base_h - below) / 2],
            )
            if kind != "plate":
                thick = 0.004 if kind == "cup" else 0.006
                _ring(
                    b,
                    r - thick / 2,
                    h - base_h,
                    thick,
                    12 if kind == "bowl" else 10,
                    [1, 1, 1, 1],
                    name,
                    base_h,
                )
            else:  # a low rim keeps objects from sliding off
                _ring(b, r - 0.002, 0.006, 0.004, 14, [1, 1, 1, 1], name, base_h)


def _add_balls(root: mjcf.RootElement) -> None:
    for i in range(NUM_BALLS):
        b = root.worldbody.add("body", name=f"ball_{i}", pos=[0, 3.0 + 0.1 * i, PARK_Z])
        b.add("freejoint", name=f"ball_{i}_free")
        b.add(
            "geom",
            name=f"ball_{i}_geom",
            type="sphere",
            size=[BALL_RADIUS],
            mass=0.004,
            rgba=[0.95, 0.95, 0.95, 1],
            friction=[0.4, 0.005, 0.0005],
            condim=3,
        )


def _add_cabinet(root: mjcf.RootElement) -> None:
    """A cabinet whose drawer slides along +x; the body origin is the cabinet's floor centre."""
    cx, cy, cz = CABINET_HALF
    wood = [0.55, 0.42, 0.3, 1]
    c = root.worldbody.add("body", name="cabinet", pos=[0, -3.0, PARK_Z])
    t = 0.006
    c.add("geom", name="cab_top", type="box", size=[cx, cy, t], pos=[0, 0, 2 * cz - t], rgba=wood)
    c.add("geom", name="cab_bottom", type="box", size=[cx, cy, t], pos=[0, 0, t], rgba=wood)
    c.add("geom", name="cab_back", type="box", size=[t, cy, cz], pos=[-cx + t, 0, cz], rgba=wood)
    for side, sign in (("l", 1), ("r", -1)):
        c.add(
            "geom",
            name=f"cab_side_{side}",
            type="box",
            size=[cx, t, cz],
            pos=[0, sign * (cy - t), cz],
            rgba=wood,
        )
    dx, dy, dz = DRAWER_HALF
    d = c.add("body", name="drawer", pos=[cx - dx + 0.0, 0, 2 * t + dz + 0.002])
    d.add(
        "joint",
        name="drawer_slide",
        type="slide",
        axis=[1, 0, 0],
        range=[0, DRAWER_TRAVEL],
        damping=3.0,
        frictionloss=0.3,
    )
    d.add("inertial", pos=[0, 0, 0], mass=0.3, diaginertia=[0.002, 0.002, 0.002])
    front = [0.8, 0.65, 0.45, 1]
    d.add("geom", name="drawer_front", type="box", size=[t, dy, dz], pos=[dx - t, 0, 0], rgba=front)
    d.add("geom", name="drawer_floor", type="box", size=[dx, dy, 0.004], pos=[0, 0, -dz + 0.004], rgba=wood)
    d.add(
        "geom", name="drawer_back", type="box", size=[t, dy, dz * 0.8], pos=[-dx + t, 0, -dz * 0.2], rgba=wood
    )
    for side, sign in (("l", 1), ("r", -1)):
        d.add(
            "geom",
            name=f"drawer_side_{side}",
            type="box",
            size=[dx, 0.004, dz * 0.8],
            pos=[0, sign * (dy - 0.004), -dz * 0.2],
            rgba=wood,
        )
    hx, hy, hz = HANDLE_HALF
    stand = HANDLE_STAND  # handle bar stands off the front so fingers fit around it
    for side, sign in (("l", 1), ("r", -1)):
        d.add(
            "geom",
            name=f"handle_post_{side}",
            type="box",
            size=[stand / 2, 0.005, hz],
            pos=[dx + stand / 2, sign * (hy - 0.005), 0],
            rgba=[0.2, 0.2, 0.2, 1],
        )
    d.add(
        "geom",
        name="handle",
        type="box",
        size=[hx, hy, hz],
        pos=[dx + stand + hx, 0, HANDLE_Z],
        rgba=[0.2, 0.2, 0.2, 1],
        friction=[1.5, 0.02, 0.002],
    )


def build_mjcf() -> mjcf.RootElement:
    """The whole tabletop as an mjcf tree (compile with to_xml_string)."""
    root = mjcf.RootElement(model="otter_tabletop")
    root.compiler.angle = "radian"
    root.option.timestep = TIMESTEP
    root.option.integrator = "implicitfast"
    root.option.cone = "elliptic"
    root.option.noslip_iterations = 0
    vis = root.visual
    vis.quality.shadowsize = 0  # shadows cost ~50x per frame; none anywhere
    vis.map.znear = 0.01
    getattr(vis, "global").offwidth = 512
    getattr(vis, "global").offheight = 512
    vis.headlight.ambient = [0.35, 0.35, 0.35]
    vis.headlight.diffuse = [0.45, 0.45, 0.45]
    vis.headlight.specular = [0.05, 0.05, 0.05]
    wb = root.worldbody
    wb.add(
        "light",
        name="key",
        pos=[0.4, 0.2, 1.4],
        dir=[-0.3, -0.15, -1],
        directional="true",
        castshadow="false",
        diffuse=[0.5, 0.5, 0.5],
        specular=[0.1, 0.1, 0.1],
    )
    wb.add(
        "light",
        name="fill",
        pos=[-0.5, -0.4, 1.2],
        dir=[0.4, 0.3, -1],
        directional="true",
        castshadow="false",
        diffuse=[0.25, 0.25, 0.25],
        specular=[0, 0, 0],
    )
    wb.add(
        "geom",
        name="floor",
        type="plane",
        size=[3, 3, 0.1],
        pos=[0, 0, -0.75],
        rgba=[0.35, 0.33, 0.3, 1],
        contype=0,
        conaffinity=0,
    )
    wb.add(
        "geom",
        name="table",
        type="box",
        size=list(TABLE_HALF),
        pos=[0, 0, -TABLE_HALF[2]],
        rgba=[0.58, 0.52, 0.45, 1],
        friction=[1.0, 0.01, 0.001],
    )
    for name, cam in PRIMARY_PLACEMENTS.items():
        wb.add(
            "camera",
            name="primary" if name == "default" else f"primary_{name}",
            pos=cam.pos,
            xyaxes=look_at_xyaxes(cam.pos, cam.lookat),
            fovy=cam.fovy,
        )
    _add_gripper(root)
    _add_objects(root)
    _add_containers(root)
    _add_balls(root)
    _add_cabinet(root)
    return root


def compile_model():
    """Compile the shared tabletop model (mujoco.MjModel)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(build_mjcf().to_xml_string())

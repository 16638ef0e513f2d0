"""Pinhole projection for the world's cameras, for analyses that relate pixels to table positions.

It lives outside ``otter_exp/envs`` and ``geometry.py`` on purpose: those files are hashed into the
dataset and corpus versions (``data.collect.env_version``, ``pretrain.corpus.world_hash``), and code
that only reads the world must not invalidate what was recorded with it. It matches what MuJoCo
renders: the camera frame is the one ``scene_model.look_at_xyaxes`` gives the MJCF camera, and
MuJoCo's ``fovy`` is the vertical field of view (the images are square).
"""

from __future__ import annotations

import math

import numpy as np


def placement_axes(cam) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(position, right, up, forward) of a fixed ``scene_model.CameraPlacement``."""
    from otter_exp.envs.scene_model import look_at_xyaxes

    right, up = np.asarray(look_at_xyaxes(cam.pos, cam.lookat)).reshape(2, 3)
    return np.asarray(cam.pos, dtype=float), right, up, np.cross(up, right)


def pinhole_project(pos, right, up, fwd, fovy: float, points, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) world points -> pixels (u, v) (M, 2) of a square ``size``-px image (u rightwards, v
    downwards, ``fovy`` in degrees) and (M,) bool: in front of the camera."""
    rel = np.asarray(points, dtype=float).reshape(-1, 3) - np.asarray(pos, dtype=float)  # (M, 3)
    depth = rel @ np.asarray(fwd, dtype=float)  # (M,)
    f = (size / 2) / math.tan(math.radians(fovy) / 2)
    safe = np.where(depth > 1e-6, depth, 1.0)
    uv = np.stack([size / 2 + f * (rel @ np.asarray(right, dtype=float)) / safe,
                   size / 2 - f * (rel @ np.asarray(up, dtype=float)) / safe], axis=1)
    return uv, depth > 1e-6


def pixel_to_height(cam, uv, z, size: int) -> np.ndarray:
    """Pixels (M, 2) of a fixed camera -> world xy (M, 2) where each pixel's ray meets height z (M,):
    the inverse of ``pinhole_project`` for points of known height (an object resting on the table)."""
    pos, right, up, fwd = placement_axes(cam)
    f = (size / 2) / math.tan(math.radians(cam.fovy) / 2)
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    ray = fwd + ((uv[:, :1] - size / 2) / f) * right - ((uv[:, 1:] - size / 2) / f) * up  # (M, 3)
    t = (np.asarray(z, dtype=float).reshape(-1) - pos[2]) / ray[:, 2]  # (M,)
    return (pos + t[:, None] * ray)[:, :2]


def patch_floor(cam, points, size: int, patch: int) -> np.ndarray:
    """(M,) table-xy error (metres) of a readout that knows exactly which ``patch``-px patch holds each
    point's image and answers with that patch's centre, back-projected to the point's height.

    Why: it is the resolution limit of any position read from one patch (a top-patch readout); a
    readout below it must use sub-patch evidence (attention shared by the patches a point straddles)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    uv, _ = pinhole_project(*placement_axes(cam), cam.fovy, points, size)
    centre = (np.floor(uv / patch) + 0.5) * patch  # (M, 2) the holding patch's centre pixel
    xy = pixel_to_height(cam, centre, points[:, 2], size)
    return np.linalg.norm(xy - points[:, :2], axis=1)

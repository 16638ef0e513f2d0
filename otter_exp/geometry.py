"""Pose geometry shared by the world, the data and the models.

Conventions (the paper's): a 10-D proprio / action vector is ``[xyz (3), r6 (6), gripper (1)]`` where
``r6`` is the first two *rows* of the rotation matrix, flattened. Actions are deltas
``T_ee^-1 T_target`` with an absolute gripper value. All functions work on torch tensors or numpy
arrays with arbitrary leading batch dimensions.
"""

from __future__ import annotations

import numpy as np
import torch

Array = torch.Tensor | np.ndarray


def _lib(x: Array):
    return torch if isinstance(x, torch.Tensor) else np


def _cross(a: Array, b: Array) -> Array:
    if isinstance(a, torch.Tensor):
        return torch.linalg.cross(a, b, dim=-1)
    return np.cross(a, b)


def _dot(a: Array, b: Array) -> Array:
    """Inner product over the last axis, kept as a trailing axis of size 1."""
    return (a * b).sum(-1)[..., None]


def _normalize(v: Array, eps: float = 1e-8) -> Array:
    """Unit vectors over the last axis; the norm is floored at eps (not offset, which would bias
    every result by eps / |v|)."""
    n = _dot(v, v) ** 0.5
    n = n.clamp_min(eps) if isinstance(n, torch.Tensor) else np.maximum(n, eps)
    return v / n


def rot6d_to_matrix(r6: Array) -> Array:
    """(..., 6) first two rows -> (..., 3, 3) rotation, by Gram-Schmidt (rows r1, r2, r1 x r2)."""
    lib = _lib(r6)
    a, b = r6[..., 0:3], r6[..., 3:6]
    r1 = _normalize(a)
    r2 = _normalize(b - _dot(r1, b) * r1)
    r3 = _cross(r1, r2)
    return lib.stack([r1, r2, r3], -2)


def matrix_to_rot6d(m: Array) -> Array:
    """(..., 3, 3) -> (..., 6): the first two rows, flattened."""
    return m[..., :2, :].reshape(*m.shape[:-2], 6)


def pose_from_vec(vec: Array) -> tuple[Array, Array]:
    """(..., >=9) [xyz, r6, ...] -> (position (..., 3), rotation (..., 3, 3))."""
    return vec[..., :3], rot6d_to_matrix(vec[..., 3:9])


def vec_from_pose(pos: Array, rot: Array) -> Array:
    """(..., 3), (..., 3, 3) -> (..., 9)."""
    r6 = matrix_to_rot6d(rot)
    return _cat([pos, r6])


def _cat(xs: list[Array]) -> Array:
    return torch.cat(xs, dim=-1) if isinstance(xs[0], torch.Tensor) else np.concatenate(xs, -1)


def _t(m: Array) -> Array:
    return np.swapaxes(m, -1, -2) if isinstance(m, np.ndarray) else m.transpose(-1, -2)


def _mv(m: Array, v: Array) -> Array:
    return (m @ v[..., None])[..., 0]


def relative(base: Array, target: Array) -> Array:
    """Delta of ``target`` in the frame of ``base``: T_base^-1 T_target.

    base, target: (..., >=9) pose vectors. Returns (..., 9) [dxyz, r6].
    """
    p0, r0 = pose_from_vec(base)
    p1, r1 = pose_from_vec(target)
    r0t = _t(r0)
    return vec_from_pose(_mv(r0t, p1 - p0), r0t @ r1)


def compose(base: Array, delta: Array) -> Array:
    """Absolute pose of a delta taken in the frame of ``base``: T_base T_delta. (..., 9)."""
    p0, r0 = pose_from_vec(base)
    dp, dr = pose_from_vec(delta)
    return vec_from_pose(p0 + _mv(r0, dp), r0 @ dr)


def delta_action(ee: Array, target: Array) -> Array:
    """10-D action from the current ee pose (..., >=9) and an absolute target (..., 10) whose last
    entry is the absolute gripper command."""
    d = relative(ee, target)
    g = target[..., 9:10]
    return _cat([d, g])


def absolute_target(ee: Array, action: Array) -> Array:
    """Inverse of delta_action: (..., >=9) ee pose and (..., 10) action -> (..., 10) absolute target."""
    a = compose(ee, action)
    g = action[..., 9:10]
    return _cat([a, g])


def quat_to_matrix(q: Array) -> Array:
    """MuJoCo quaternion (w, x, y, z), (..., 4) -> (..., 3, 3)."""
    lib = _lib(q)
    q = _normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    if lib is np:
        return np.stack([np.stack(r, -1) for r in rows], -2)
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """(3, 3) numpy rotation -> MuJoCo quaternion (w, x, y, z), w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q = np.asarray(q)
    return q if q[0] >= 0 else -q

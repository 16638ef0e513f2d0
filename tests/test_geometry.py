"""Round trips of the pose helpers, in numpy and torch, batched and not."""

import numpy as np
import pytest
import torch

from otter_exp import geometry as g


def _random_rot(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return g.quat_to_matrix(q)


def _random_pose(rng, n):
    r = _random_rot(rng, n)
    return np.concatenate([rng.normal(size=(n, 3)), g.matrix_to_rot6d(r), rng.uniform(size=(n, 1))], -1)


def test_quat_to_matrix_is_a_rotation():
    rng = np.random.default_rng(0)
    r = _random_rot(rng, 16)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-10)


def test_quat_matrix_round_trip_including_near_pi():
    rng = np.random.default_rng(1)
    mats = list(_random_rot(rng, 20)) + [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0])]
    for m in mats:
        np.testing.assert_allclose(g.quat_to_matrix(g.matrix_to_quat(m)), m, atol=1e-9)


def test_rot6d_round_trip_and_gram_schmidt():
    rng = np.random.default_rng(2)
    r = _random_rot(rng, 8)
    np.testing.assert_allclose(g.rot6d_to_matrix(g.matrix_to_rot6d(r)), r, atol=1e-9)
    noisy = g.matrix_to_rot6d(r) * 3.0 + rng.normal(scale=0.01, size=(8, 6))
    m = g.rot6d_to_matrix(noisy)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-6)


@pytest.mark.parametrize("lib", ["numpy", "torch"])
def test_delta_action_absolute_target_round_trip(lib):
    rng = np.random.default_rng(3)
    ee, target = _random_pose(rng, 5), _random_pose(rng, 5)
    if lib == "torch":
        ee, target = torch.as_tensor(ee), torch.as_tensor(target)
    a = g.delta_action(ee, target)
    back = g.absolute_target(ee, a)
    assert a.shape == (5, 10)
    np.testing.assert_allclose(np.asarray(back), np.asarray(target), atol=1e-8)
    np.testing.assert_allclose(np.asarray(a[..., 9]), np.asarray(target[..., 9]))  # gripper stays absolute


def test_delta_of_identical_poses_is_identity():
    rng = np.random.default_rng(4)
    p = _random_pose(rng, 3)
    d = g.relative(p, p)
    np.testing.assert_allclose(d[..., :3], 0.0, atol=1e-9)
    np.testing.assert_allclose(d[..., 3:9], np.broadcast_to([1, 0, 0, 0, 1, 0], (3, 6)), atol=1e-9)


def test_delta_translation_is_in_the_ee_frame():
    ee = np.concatenate([[0.1, 0.2, 0.3], g.matrix_to_rot6d(np.diag([1.0, -1.0, -1.0])), [0.0]])
    target = ee.copy()
    target[2] -= 0.05  # 5 cm down in the world = 5 cm along the ee's z (which points down)
    np.testing.assert_allclose(g.delta_action(ee, target)[:3], [0.0, 0.0, 0.05], atol=1e-12)

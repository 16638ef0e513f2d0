"""Scene placement, rendering and segmentation on the shared compiled model."""

import numpy as np
import pytest

from otter_exp.envs.catalog import ContainerSpec, DrawerSpec, ObjectSpec
from otter_exp.envs.scene import CameraPose, TabletopScene


@pytest.fixture(scope="module")
def scene():
    s = TabletopScene(image_size=48)
    yield s
    s.close()


OBJS = [
    ObjectSpec("red", "cube", "large", (0.05, -0.05), 0.3),
    ObjectSpec("blue", "sphere", "medium", (-0.06, 0.06)),
    ObjectSpec("green", "cylinder", "small", (0.08, 0.12)),
]


def test_place_sets_poses_and_hides_the_rest(scene):
    scene.place(OBJS, containers=[ContainerSpec("bowl", "gray", (-0.1, -0.15))])
    pos = scene.object_positions()
    np.testing.assert_allclose(pos[:, :2], [o.xy for o in OBJS], atol=1e-6)
    assert pos[0, 2] == pytest.approx(0.030, abs=1e-3)  # a large cube rests on its half height
    rgb, seg = scene.render("primary", segmentation=True)
    assert rgb.shape == (48, 48, 3) and rgb.dtype == np.uint8
    assert seg.shape == (48, 48)
    assert set(np.unique(seg)) == {-1, 0, 1, 2}
    # A new, smaller scene: the former objects' slots must vanish from the image.
    scene.place(OBJS[:1])
    _, seg = scene.render("primary", segmentation=True)
    assert set(np.unique(seg)) == {-1, 0}


def test_render_cameras_and_sizes(scene):
    scene.place(OBJS, drawer=DrawerSpec((-0.1, 0.2), 0.5))
    assert scene.drawer_opening() == pytest.approx(0.5)
    assert scene.render("wrist").shape == (48, 48, 3)
    assert scene.render(CameraPose((0, 0, 0), 0.7, 120, -30), size=(40, 64)).shape == (40, 64, 3)
    with pytest.raises(KeyError, match="known cameras"):
        scene.render("overhead")


def test_pool_limits_are_reported(scene):
    with pytest.raises(ValueError, match="at most"):
        scene.place([ObjectSpec("red", "cube", "small", (0.0, 0.0))] * 6)


def test_objects_rest_stably(scene):
    scene.place(OBJS, containers=[ContainerSpec("cup", "red", (-0.1, -0.15))], balls_in_cup=5)
    start = scene.object_positions()
    assert scene.step(250) == ""
    np.testing.assert_allclose(scene.object_positions(), start, atol=3e-3)
    balls = scene.ball_positions()
    assert len(balls) == 5
    assert np.all(np.linalg.norm(balls[:, :2] - [-0.1, -0.15], axis=-1) < 0.028)

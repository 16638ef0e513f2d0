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


def test_renders_from_several_threads_take_turns(monkeypatch):
    """Mesa's software renderer segfaulted when the env pool's threads rendered at once: every render of
    the process holds envs.scene.GL_LOCK, so at most one GL render runs at any moment."""
    import threading
    import time

    import mujoco

    from otter_exp.envpool import release_gl_context

    scenes = [TabletopScene(image_size=32) for _ in range(3)]
    for s in scenes:
        s.render("primary")  # renderers made before the wrapper
        release_gl_context()  # an EGL context is current in one thread only (envpool.py)
    inside, most, guard = [0], [0], threading.Lock()
    real = mujoco.Renderer.render

    def counting(self, *a, **k):
        with guard:
            inside[0] += 1
            most[0] = max(most[0], inside[0])
        try:
            time.sleep(0.002)  # widen the window an unlocked caller would overlap in
            return real(self, *a, **k)
        finally:
            with guard:
                inside[0] -= 1

    monkeypatch.setattr(mujoco.Renderer, "render", counting)
    images = []

    def work(s):
        images.extend(s.render(cam) for cam in ("primary", "wrist") * 4)
        release_gl_context()

    threads = [threading.Thread(target=work, args=(s,)) for s in scenes]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for s in scenes:
        s.close()
        release_gl_context()
    assert len(images) == 24 and all(im.shape == (32, 32, 3) for im in images)
    assert most[0] == 1


def test_a_snapshot_renders_the_pixels_of_its_moment(scene):
    """Deferred rendering (the collector's, data/expert_rollout.py) draws a frame from copies of the
    arrays a render reads; it must give the live render's pixels, also after the scene moved on."""
    scene.place(OBJS, containers=[ContainerSpec("bowl", "gray", (-0.1, -0.15))])
    scene.set_gripper_target((0.05, -0.05, 0.12), np.diag([1.0, -1.0, -1.0]), 1.0)
    snaps, live = [], []
    for _ in range(4):
        assert scene.step(25) == ""
        snaps.append(scene.snapshot())
        live.append({c: scene.render(c) for c in ("primary", "wrist")})
    assert not np.array_equal(live[0]["wrist"], live[-1]["wrist"])  # the gripper moved in between
    for snap, frames in zip(snaps, live):
        for cam, img in frames.items():
            np.testing.assert_array_equal(scene.render(cam, snapshot=snap), img)
    rgb, seg = scene.render("primary", segmentation=True, snapshot=snaps[0])
    np.testing.assert_array_equal(rgb, live[0]["primary"])
    assert set(np.unique(seg)) == {-1, 0, 1, 2}
    # Drawing a snapshot leaves the live state alone.
    np.testing.assert_array_equal(scene.render("wrist"), live[-1]["wrist"])

"""Pinhole projection of the fixed cameras against what MuJoCo renders, and the patch floor."""

import numpy as np
import pytest

from otter_exp.envs.catalog import ObjectSpec
from otter_exp.envs.scene import TabletopScene
from otter_exp.envs.scene_model import PRIMARY_PLACEMENTS
from otter_exp.projection import patch_floor, pinhole_project, pixel_to_height, placement_axes

CAM = PRIMARY_PLACEMENTS["default"]


@pytest.fixture(scope="module")
def scene():
    s = TabletopScene(image_size=96, embodiment="default")
    yield s
    s.close()


@pytest.mark.parametrize("xy", [(0.0, 0.0), (0.1, -0.15), (-0.12, 0.18)])
def test_projection_lands_on_the_rendered_object(scene, xy):
    scene.place([ObjectSpec("red", "sphere", "medium", xy)])
    _, seg = scene.render("primary", segmentation=True)
    centre = scene.object_positions()[0]
    uv, front = pinhole_project(*placement_axes(CAM), CAM.fovy, centre, 96)
    u, v = uv[0]
    assert front.all()
    rows, cols = np.nonzero(seg == 0)
    assert seg[int(v), int(u)] == 0  # the projected centre is on the object's pixels
    # A sphere's silhouette is centred on its projected centre to within a pixel.
    assert abs(cols.mean() + 0.5 - u) < 1.0 and abs(rows.mean() + 0.5 - v) < 1.0


def test_axes_match_the_compiled_camera(scene):
    pos, right, up, fwd = placement_axes(CAM)
    cid = scene.camera_id("primary")
    rot = scene.data.cam_xmat[cid].reshape(3, 3)
    np.testing.assert_allclose(scene.data.cam_xpos[cid], pos, atol=1e-6)
    np.testing.assert_allclose(np.stack([right, up, -fwd], 1), rot, atol=1e-5)
    assert float(scene.model.cam_fovy[cid]) == pytest.approx(CAM.fovy)


def test_back_projection_inverts_projection():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.15, 0.15, 50), rng.uniform(-0.2, 0.2, 50),
                           rng.uniform(0, 0.05, 50)])
    uv, _ = pinhole_project(*placement_axes(CAM), CAM.fovy, pts, 96)
    np.testing.assert_allclose(pixel_to_height(CAM, uv, pts[:, 2], 96), pts[:, :2], atol=1e-6)


def test_patch_floor_is_zero_at_patch_centres_and_scales_with_the_patch():
    centre = pixel_to_height(CAM, [[44.0, 52.0]], [0.02], 96)  # the centre of patch (5, 6) at 8 px
    assert patch_floor(CAM, [[*centre[0], 0.02]], 96, 8)[0] == pytest.approx(0.0, abs=1e-9)
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-0.12, 0.12, 400), rng.uniform(-0.19, 0.19, 400),
                           np.full(400, 0.02)])
    f8, f4 = patch_floor(CAM, pts, 96, 8).mean(), patch_floor(CAM, pts, 96, 4).mean()
    assert 0.4 < f4 / f8 < 0.6  # half the patch, half the floor
    assert 0.01 < f8 < 0.05  # an 8-px patch at 96 px spans a few cm of table

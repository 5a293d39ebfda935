"""Known-answer tests of the synthetic renderer: projection, z-buffer, near-plane clipping, mip levels."""

from __future__ import annotations

import numpy as np
import pytest

from loopgnn_ros.core.geometry import BODY_T_OPTICAL
from loopgnn_ros.core.types import CameraIntrinsics
from loopgnn_ros.data.synth.render import Renderer
from loopgnn_ros.data.synth.world import GroundMap, World, wall_face

INTR = CameraIntrinsics(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)
CAM_HEIGHT = 1.5


def camera_pose() -> np.ndarray:
    """Camera at (0, 0, 1.5) looking along world +x."""
    pose = BODY_T_OPTICAL.copy()
    pose[:3, 3] = [0.0, 0.0, CAM_HEIGHT]
    return pose


def make_world(faces: list) -> World:
    ground = GroundMap(
        dirt=np.zeros((80, 80), np.float32), origin=np.array([-10.0, -10.0]), resolution=0.25, seed=0
    )
    return World(faces=faces, objects=[], ground=ground)


def project(point: np.ndarray, pose: np.ndarray) -> np.ndarray:
    p = np.linalg.inv(pose) @ np.append(point, 1.0)
    return np.array([INTR.fx * p[0] / p[2] + INTR.cx, INTR.fy * p[1] / p[2] + INTR.cy])


def plain(width: int, height: int, colour: tuple[int, int, int]) -> np.ndarray:
    tex = np.empty((height, width, 3), np.uint8)
    tex[:] = colour
    return tex


@pytest.mark.parametrize("distance", [6.0, 10.0, 25.0])
def test_texel_projects_where_the_pinhole_model_says(distance: float) -> None:
    # a 4 m x 3 m wall facing the camera (front normal -x), yaw -90 deg: TL at y=+2 (camera's left)
    face = wall_face(np.array([distance, 0.0]), -np.pi / 2, (4.0, 3.0), "concrete", 1)
    assert np.allclose(face.normal, [-1.0, 0.0, 0.0])
    tex = plain(400, 300, (255, 255, 255))
    tex[100:110, 250:260] = (255, 0, 0)
    world = make_world([face])
    renderer = Renderer(world, INTR)
    renderer.set_texture(face, tex)
    image = renderer.render(camera_pose())
    red = (image[..., 0] > 180) & (image[..., 1] < 120) & (image[..., 2] < 120)
    assert red.sum() > 0
    ys, xs = np.nonzero(red)
    weights = (image[ys, xs, 0].astype(float) - image[ys, xs, 1]) ** 2
    found = np.array([np.average(xs, weights=weights), np.average(ys, weights=weights)])
    c = face.corners
    point = c[0] + (c[1] - c[0]) * (254.5 / 400) + (c[3] - c[0]) * (104.5 / 300)
    expected = project(point, camera_pose())
    assert np.linalg.norm(found - expected) < 0.5
    # the wall's corners are where the pinhole model puts them
    tl = project(c[0], camera_pose())
    assert np.all(image[int(tl[1]) + 3, int(tl[0]) + 3] > 200)
    assert not np.all(image[int(tl[1]) - 3, int(tl[0]) - 3] > 200)


@pytest.mark.parametrize("near_first", [True, False])
def test_zbuffer_keeps_the_nearer_quad(near_first: bool) -> None:
    near = wall_face(np.array([5.0, 0.0]), -np.pi / 2, (2.0, 3.0), "concrete", 1)
    far = wall_face(np.array([10.0, 0.0]), -np.pi / 2, (8.0, 3.0), "concrete", 2)
    world = make_world([near, far] if near_first else [far, near])
    renderer = Renderer(world, INTR)
    renderer.set_texture(near, plain(200, 300, (0, 255, 0)))
    renderer.set_texture(far, plain(800, 300, (255, 0, 0)))
    image, inv_z = renderer.render_with_depth(camera_pose())
    centre = project(np.array([5.0, 0.0, 1.0]), camera_pose()).astype(int)
    assert tuple(image[centre[1], centre[0]]) == (0, 255, 0)
    assert inv_z[centre[1], centre[0]] == pytest.approx(1 / 5.0, rel=1e-4)
    side = project(np.array([10.0, 3.0, 1.0]), camera_pose()).astype(int)  # only the far wall
    assert tuple(image[side[1], side[0]]) == (255, 0, 0)
    assert inv_z[side[1], side[0]] == pytest.approx(1 / 10.0, rel=1e-4)


def test_wall_passing_behind_the_camera_is_clipped_and_depth_is_exact() -> None:
    # a wall along the x axis at y = +2 (the camera's left), from 5 m behind to 30 m ahead, front facing -y
    wall = wall_face(np.array([12.5, 2.0]), 0.0, (35.0, 4.0), "concrete", 3)
    assert np.allclose(wall.normal, [0.0, -1.0, 0.0])
    world = make_world([wall])
    renderer = Renderer(world, INTR)
    renderer.set_texture(wall, plain(1000, 100, (0, 0, 255)))
    image, inv_z = renderer.render_with_depth(camera_pose())
    rot = camera_pose()[:3, :3]
    for x, y in [(2, 240), (40, 100), (100, 300)]:
        ray = rot @ (np.linalg.inv(INTR.matrix) @ np.array([x, y, 1.0]))
        expected = ray[1] / 2.0  # hit y = 2 at depth 2 / ray_y
        assert tuple(image[y, x]) == (0, 0, 255)
        assert inv_z[y, x] == pytest.approx(expected, rel=1e-4)


def test_ground_and_sky() -> None:
    renderer = Renderer(make_world([]), INTR)
    image, inv_z = renderer.render_with_depth(camera_pose())
    # rows below the principal point see the ground at depth 1.5 * fy / (y - cy)
    y = 400
    assert inv_z[y, 320] == pytest.approx((y - INTR.cy) / (INTR.fy * CAM_HEIGHT), rel=1e-4)
    assert np.all(inv_z[:200] == 0)  # sky
    sky = image[:200].reshape(-1, 3).astype(float)
    assert sky[:, 2].mean() > sky[:, 0].mean()  # bluish
    assert image[300:].std() > 10  # textured ground


def test_set_texture_rejects_bad_shapes() -> None:
    face = wall_face(np.array([5.0, 0.0]), 0.0, (2.0, 2.0), "concrete", 1)
    renderer = Renderer(make_world([face]), INTR)
    with pytest.raises(ValueError, match="texture"):
        renderer.set_texture(face, np.zeros((4, 4), np.uint8))

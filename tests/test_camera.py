"""Camera projection: exact against OpenCV and against points whose pixels are known by construction."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tapvla_convert.errors import CalibrationError
from tapvla_convert.geometry.calibration_io import read_camera_info_yaml
from tapvla_convert.geometry.camera import CameraModel
from tapvla_convert.geometry.transforms import invert_transform, make_transform, quat_to_matrix
from tapvla_convert.util.resources import data_dir

K = np.array([[615.2, 0.0, 322.4], [0.0, 615.0, 238.1], [0.0, 0.0, 1.0]])
D5 = np.array([0.0905, -0.2010, 0.0004, -0.0008, 0.0870])
D8 = np.array([0.21, -0.35, 0.0005, -0.0007, 0.12, 0.15, -0.28, 0.09])


def _random_points(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.2, 3.0, n)
    # Inside the field of view (|x/z| < 0.5, |y/z| < 0.38), where the calibration holds.
    return np.stack([rng.uniform(-0.5, 0.5, n) * z, rng.uniform(-0.38, 0.38, n) * z, z], axis=-1)


@pytest.mark.parametrize(("model", "D"), [("plumb_bob", D5), ("rational_polynomial", D8), ("plumb_bob", np.zeros(5))])
def test_projection_matches_opencv(model: str, D: np.ndarray) -> None:
    cam = CameraModel(640, 480, K, D, model)
    pts = _random_points(2000)
    uv, front = cam.project(pts)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, D)
    assert front.all()
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-9


def test_known_points_land_on_known_pixels() -> None:
    cam = CameraModel(640, 480, K, np.zeros(5))
    # On the optical axis: the principal point, at any depth.
    uv, _ = cam.project(np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 7.0]]))
    assert np.allclose(uv, [[322.4, 238.1], [322.4, 238.1]], atol=1e-12)
    # x right, y down: a point 0.1 m right and 0.05 m down at 1 m -> fx * 0.1, fy * 0.05 from the centre.
    uv, _ = cam.project(np.array([[0.1, 0.05, 1.0]]))
    assert np.allclose(uv, [[322.4 + 61.52, 238.1 + 30.75]], atol=1e-12)


def test_points_behind_or_on_the_camera_are_flagged() -> None:
    cam = CameraModel(640, 480, K, D5)
    uv, front = cam.project(np.array([[0.1, 0.0, -1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    assert front.tolist() == [False, False, True]
    assert np.isnan(uv[:2]).all() and np.isfinite(uv[2]).all()


def test_world_projection_uses_the_extrinsics() -> None:
    cam = CameraModel(640, 480, K, D5)
    T_world_cam = make_transform(quat_to_matrix([-0.348693, 0.819017, -0.419245, 0.178491]), [0.0, 0.5, 0.68])
    pts_cam = _random_points(100, seed=3)
    world = pts_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    uv_w, _ = cam.project_world(world, T_world_cam)
    uv_c, _ = cam.project(pts_cam)
    assert np.abs(uv_w - uv_c).max() < 1e-9
    # Batched poses broadcast over points.
    poses = np.stack([T_world_cam, T_world_cam])
    uv_b, _ = cam.project_world(np.stack([world, world]), poses[:, None])
    assert np.abs(uv_b - uv_c[None]).max() < 1e-9
    assert np.allclose(invert_transform(poses) @ poses, np.eye(4), atol=1e-12)


def test_pixel_rays_invert_the_projection() -> None:
    info = read_camera_info_yaml(data_dir("calibration") / "paper_rig" / "wrist_d405.yaml")
    cam = info.camera_model()
    rays = cam.pixel_rays()
    uv, front = cam.project(rays.reshape(-1, 3))
    grid = np.stack(np.meshgrid(np.arange(cam.width), np.arange(cam.height)), axis=-1).reshape(-1, 2)
    assert front.all()
    assert np.abs(uv - grid).max() < 1e-6


def test_in_image_uses_pixel_edges() -> None:
    cam = CameraModel(640, 480, K)
    uv = np.array([[-0.5, 0.0], [-0.51, 0.0], [639.5, 479.5], [639.6, 10.0], [np.nan, 3.0]])
    assert cam.in_image(uv).tolist() == [True, False, True, False, False]


def test_bad_distortion_is_refused() -> None:
    with pytest.raises(CalibrationError, match="fisheye"):
        CameraModel(640, 480, K, D5, "fisheye")
    with pytest.raises(CalibrationError, match="at most 5"):
        CameraModel(640, 480, K, D8, "plumb_bob")

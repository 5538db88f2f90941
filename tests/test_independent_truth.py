"""Ground truth that does not share the pipeline's geometry.

The synthetic recorder and the pipeline both build the gel mounts, the camera mounts and
intrinsics and the tactile grid from the same rig config and the same code
(``rig_geometry``, ``quat_to_matrix``, ``cell_centres_px``, ``SensorPlane``), so an error
there cancels out of every accuracy test that compares one with the other. The references
here are written out by hand instead:

* gel poses: the modified-DH flange of ``tests/franka_dh.py`` composed with the hand, finger
  and gel frames as literals read off ``calibration/franka_panda_gelsight.urdf`` and the
  config's ``tactile[]`` entries (no URDF parser, no ``make_transform`` / ``quat_to_matrix``);
* grid points: cell centres and sensor-plane points of small sensors computed by hand;
* rotations: ``quat_to_matrix`` against matrices written out and Rodrigues' formula coded
  here; ``camera_link_to_optical`` against the REP-103 matrix;
* the drawn vectors of a synthetic ``medicine`` recording against the hand-written gel pose,
  grid and camera models (intrinsics and extrinsics as literals from the calibration files),
  and the measured shear, lifted with the hand-written mount, against world gravity.
"""

from __future__ import annotations

from pathlib import Path

import franka_dh  # tests/ helper: the DH table, independent of the URDF
import numpy as np
import pytest
from click.testing import CliRunner

from tapvla_convert.config import load_rig
from tapvla_convert.geometry.calibration_io import Intrinsics
from tapvla_convert.geometry.rig import TactileSensor
from tapvla_convert.geometry.sensor import SensorPlane, cell_centres_px, mean_pool
from tapvla_convert.geometry.transforms import (
    R_LINK_OPTICAL,
    camera_link_to_optical,
    make_transform,
    matrix_to_quat,
    quat_to_matrix,
)
from tapvla_convert.rig import rig_geometry

PAPER_RIG = Path(__file__).resolve().parents[1] / "examples" / "paper_rig.yaml"
S = np.sqrt(0.5)

# ----------------------------------------------------------------------------- hand-written rig

# calibration/franka_panda_gelsight.urdf, joint panda_hand_joint (panda_link8 -> panda_hand):
# origin xyz="0 0 0", rpy="0 0 -0.7853981633974483": the hand is the flange turned -45 deg about z.
# Rz(-45 deg) = [[cos, sin, 0], [-sin, cos, 0], [0, 0, 1]] with cos = sin = sqrt(1/2).
R_FLANGE_HAND = np.array([[S, S, 0.0], [-S, S, 0.0], [0.0, 0.0, 1.0]])

# URDF panda_finger_joint1 (panda_hand -> panda_leftfinger): origin xyz="0 0 0.0584", prismatic, axis "0 1 0";
# panda_finger_joint2 (-> panda_rightfinger): the same origin, axis "0 -1 0", <mimic joint="panda_finger_joint1"/>.
# Config robot.finger_joint_per_width: 0.5, so each finger slides half the gripper width.
FINGER_Z = 0.0584
FINGER_AXIS_Y = {"left": 1.0, "right": -1.0}

# Config tactile[left].T_link_sensor on panda_leftfinger: translation [0, 0, 0.045] (the fingertip pad, 45 mm
# along the finger), rotation xyzw [0.70710678, 0, 0, 0.70710678] = +90 deg about the finger's x; the URDF's
# left_gelsight_joint says the same (xyz="0 0 0.045" rpy="1.5707963267948966 0 0").
# Rx(+90 deg) = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]: gel x = finger x, gel y = finger z (along the finger),
# gel z (outward normal) = -finger y, towards the right finger.
# tactile[right].T_link_sensor: translation [0, 0, 0.045], rotation xyzw [0, 0.70710678, 0.70710678, 0] =
# 180 deg about (y + z) / sqrt 2; URDF right_gelsight_joint rpy="1.5707963267948966 0 3.141592653589793".
# R = 2 n n^T - I = [[-1, 0, 0], [0, 0, 1], [0, 1, 0]]: gel x = -finger x (mirrored), gel y = finger z,
# gel z = +finger y, towards the left finger.
GEL_Z = 0.045
R_FINGER_GEL = {
    "left": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "right": np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]),
}
SENSORS = ("left", "right")  # config order: the drawn segments number the cells in this order

# Config tactile[]: image 320 x 240 px, m_per_px 5.8e-5, axes {u: "+x", v: "-y"}, grid 6 rows x 8 cols (both gels).
GEL_W, GEL_H, GEL_M_PER_PX, ROWS, COLS = 320, 240, 5.8e-5, 6, 8


def hand_grid_points() -> np.ndarray:
    """Cell centres of the paper rig's gels in the sensor frame ``(48, 3)``, by hand: 40 x 40 px cells, centres at
    u = 19.5 + 40 j, v = 19.5 + 40 i (the mean of each cell's pixel indices); image centre (159.5, 119.5);
    x = (u - 159.5) * m_per_px, y = -(v - 119.5) * m_per_px, z = 0."""
    i, j = np.meshgrid(np.arange(ROWS), np.arange(COLS), indexing="ij")
    x = (19.5 + 40.0 * j - 159.5) * GEL_M_PER_PX
    y = -(19.5 + 40.0 * i - 119.5) * GEL_M_PER_PX
    return np.stack([x, y, np.zeros_like(x)], axis=-1).reshape(-1, 3)


def hand_pose(R: np.ndarray, t: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def hand_gel_poses(q: np.ndarray, width: np.ndarray) -> dict[str, np.ndarray]:
    """``T_base_gel`` ``(N, 4, 4)`` per gel: DH flange @ hand @ finger slide @ gel frame, all written above."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    width = np.broadcast_to(np.asarray(width, dtype=np.float64), (q.shape[0],))
    T_flange = franka_dh.fk_batch(q, width)["panda_link8"]
    T_hand = T_flange @ hand_pose(R_FLANGE_HAND, (0.0, 0.0, 0.0))
    out = {}
    for name in SENSORS:
        T_finger = np.broadcast_to(np.eye(4), (q.shape[0], 4, 4)).copy()
        T_finger[:, 1, 3] = FINGER_AXIS_Y[name] * 0.5 * width
        T_finger[:, 2, 3] = FINGER_Z
        out[name] = T_hand @ T_finger @ hand_pose(R_FINGER_GEL[name], (0.0, 0.0, GEL_Z))
    return out


def rodrigues(axis: np.ndarray | tuple[float, float, float], angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` about ``axis``: R = I + sin(a) K + (1 - cos(a)) K^2 (K = [n]_x)."""
    n = np.asarray(axis, dtype=np.float64)
    n = n / np.linalg.norm(n)
    K = np.array([[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def quat_by_rodrigues(q: tuple[float, float, float, float]) -> np.ndarray:
    """A unit quaternion [qx, qy, qz, qw] as its axis and angle (angle = 2 atan2(|v|, w)) through :func:`rodrigues`."""
    v, w = np.asarray(q[:3], dtype=np.float64), float(q[3])
    return rodrigues(v, 2.0 * np.arctan2(np.linalg.norm(v), w))


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (rad) of ``Ra^T Rb`` per matrix of a batch, from its skew part (well conditioned for small angles)
    and its trace (so 90 and 180 deg errors read as such)."""
    R = np.swapaxes(Ra, -1, -2) @ Rb
    skew = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arctan2(np.linalg.norm(skew, axis=-1) / 2.0, cos)


# The cameras, as literals from the calibration files (not through calibration_io):
# calibration/paper_rig/{left,right}_shoulder_d435.yaml and wrist_d405.yaml: size, camera_matrix (fx, cx, fy, cy),
# plumb_bob distortion_coefficients (k1, k2, p1, p2, k3); extrinsics.yaml: T_panda_link0_optical (translation,
# rotation xyzw); wrist_handeye.yaml (easy_handeye, eye on hand): T_panda_hand_optical (x y z, qx qy qz qw).
CAMERAS = {
    "left_shoulder": {"size": (640, 480), "f": (615.2, 615.0), "c": (322.4, 238.1), "D": (0.0905, -0.2010, 0.0004, -0.0008, 0.0870),
                      "parent": "base", "t": (0.0, 0.5, 0.68), "q": (-0.348693, 0.819017, -0.419245, 0.178491)},
    "right_shoulder": {"size": (640, 480), "f": (613.8, 613.6), "c": (318.9, 243.0), "D": (0.0871, -0.1894, -0.0006, 0.0005, 0.0792),
                       "parent": "base", "t": (0.0, -0.5, 0.68), "q": (-0.819017, 0.348693, -0.178491, 0.419245)},
    "wrist": {"size": (424, 240), "f": (217.6, 217.4), "c": (212.3, 119.6), "D": (-0.0512, 0.0418, 0.0002, -0.0003, -0.0097),
              "parent": "hand", "t": (0.065, 0.0, 0.015), "q": (-0.217555, -0.217555, 0.672807, 0.672807)},
}


def hand_camera_poses(name: str, q: np.ndarray, width: np.ndarray) -> np.ndarray:
    """``T_base_optical`` ``(N, 4, 4)`` of a camera: fixed, or the DH hand pose times the hand-eye literal."""
    c = CAMERAS[name]
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    T = hand_pose(quat_by_rodrigues(c["q"]), c["t"])
    if c["parent"] == "base":
        return np.broadcast_to(T, (q.shape[0], 4, 4)).copy()
    T_hand = franka_dh.fk_batch(q, np.broadcast_to(width, (q.shape[0],)))["panda_link8"] @ hand_pose(R_FLANGE_HAND, (0.0, 0.0, 0.0))
    return T_hand @ T


def hand_project(name: str, T_base_cam: np.ndarray, pts_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole + plumb_bob (ROS / OpenCV formula, written here) of base-frame points ``(N, P, 3)`` -> pixels, in front."""
    c = CAMERAS[name]
    R, t = T_base_cam[:, None, :3, :3], T_base_cam[:, None, :3, 3]
    pc = np.einsum("npji,npj->npi", np.broadcast_to(R, pts_base.shape[:2] + (3, 3)), pts_base - t)  # R^T (p - t)
    z = pc[..., 2]
    x, y = pc[..., 0] / z, pc[..., 1] / z
    k1, k2, p1, p2, k3 = c["D"]
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([c["f"][0] * xd + c["c"][0], c["f"][1] * yd + c["c"][1]], axis=-1), z > 1e-3


# The wrist camera's intrinsics come from a CameraInfo topic in the config; rig_geometry needs them given.
WRIST_INFO = Intrinsics(424, 240, np.array([[217.6, 0.0, 212.3], [0.0, 217.4, 119.6], [0.0, 0.0, 1.0]]),
                        np.array([-0.0512, 0.0418, 0.0002, -0.0003, -0.0097]), "plumb_bob")


# ----------------------------------------------------------------------------- gel poses


@pytest.fixture(scope="module")
def paper_geometry():
    return rig_geometry(load_rig(PAPER_RIG), {"wrist": WRIST_INFO})


def _configs() -> tuple[np.ndarray, np.ndarray]:
    q, w = franka_dh.random_configs(40, seed=11)
    ready = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
    widths = np.array([0.0, 0.012, 0.04, 0.08])
    q = np.concatenate([np.tile(ready, (4, 1)), q])
    return q, np.concatenate([widths, np.resize(widths, len(w))])


def test_gel_poses_match_the_hand_written_mount(paper_geometry) -> None:
    """rig_geometry's ``sensor:<name>`` poses (config mount on the URDF's finger links) vs the DH flange composed
    with the hand, finger and gel frames written out by hand."""
    q, w = _configs()
    got = paper_geometry.poses(q, w)
    ref = hand_gel_poses(q, w)
    for name in SENSORS:
        pos = float(np.linalg.norm(got[f"sensor:{name}"][:, :3, 3] - ref[name][:, :3, 3], axis=1).max())
        rot = float(rotation_angle(ref[name][:, :3, :3], got[f"sensor:{name}"][:, :3, :3]).max())
        print(f"{name} gel: max position error {pos:.2e} m, max rotation error {rot:.2e} rad over {len(q)} configurations")
        assert pos <= 1e-6 and rot <= 1e-6, f"{name} gel: position error {pos:.3g} m, rotation error {rot:.3g} rad"


def test_the_gels_face_each_other_one_width_apart(paper_geometry) -> None:
    """What the URDF's comment promises, from the pipeline's poses alone: the normals are opposite, the left normal
    points at the right gel, the gel surfaces are exactly the gripper width apart, and both gels share their y
    axis (along the finger) while their x axes are mirrored."""
    q, w = _configs()
    got = paper_geometry.poses(q, w)
    L, R = got["sensor:left"], got["sensor:right"]
    gap = R[:, :3, 3] - L[:, :3, 3]
    assert np.allclose(gap, w[:, None] * L[:, :3, 2], atol=1e-9)
    assert np.allclose(L[:, :3, 2], -R[:, :3, 2], atol=1e-9)
    assert np.allclose(L[:, :3, 1], R[:, :3, 1], atol=1e-9) and np.allclose(L[:, :3, 0], -R[:, :3, 0], atol=1e-9)


# ----------------------------------------------------------------------------- grid points by hand


def _sensor(plane: SensorPlane, rows: int, cols: int) -> TactileSensor:
    return TactileSensor("s", "link", np.eye(4), plane, rows, cols)


def test_grid_points_of_an_evenly_divided_sensor() -> None:
    """8 x 6 px, 2 rows x 4 cols: cells are columns [0,2) [2,4) [4,6) [6,8) and rows [0,3) [3,6), so the centres are
    u = 0.5, 2.5, 4.5, 6.5 and v = 1, 4. Image centre ((8-1)/2, (6-1)/2) = (3.5, 2.5); 1 mm per px."""
    plane = SensorPlane(8, 6, 1e-3, "+x", "-y")
    expected_uv = np.array([[[0.5, 1.0], [2.5, 1.0], [4.5, 1.0], [6.5, 1.0]],
                            [[0.5, 4.0], [2.5, 4.0], [4.5, 4.0], [6.5, 4.0]]])
    np.testing.assert_array_equal(cell_centres_px(8, 6, 2, 4), expected_uv)
    # u = +x: x = (u - 3.5) mm; v = -y: y = -(v - 2.5) mm.
    expected_xy = np.array([[[-3.0, 1.5], [-1.0, 1.5], [1.0, 1.5], [3.0, 1.5]],
                            [[-3.0, -1.5], [-1.0, -1.5], [1.0, -1.5], [3.0, -1.5]]]) * 1e-3
    np.testing.assert_allclose(plane.pixel_to_sensor(expected_uv), expected_xy, atol=1e-15)
    grid = _sensor(plane, 2, 4).grid_points()
    np.testing.assert_allclose(grid[..., :2], expected_xy, atol=1e-15)
    assert grid.shape == (2, 4, 3) and np.all(grid[..., 2] == 0.0)


def test_grid_points_with_partial_cells_average_their_real_pixels() -> None:
    """8 x 6 px in 2 rows x 3 cols: 8 px do not split in 3, so the column cells are [0,3) [3,5) [5,8) (edges
    round(8 k / 3) = 0, 3, 5, 8; widths 3, 2, 3); each centre is the mean of its own pixel indices:
    (0+1+2)/3 = 1, (3+4)/2 = 3.5, (5+6+7)/3 = 6. 10 x 7 px in 3 x 2: rows [0,2) [2,5) [5,7) (edges round(7 k / 3)
    = 0, 2, 5, 7) -> v = 0.5, 3, 5.5; columns [0,5) [5,10) -> u = 2, 7."""
    np.testing.assert_array_equal(cell_centres_px(8, 6, 2, 3)[0, :, 0], [1.0, 3.5, 6.0])
    np.testing.assert_array_equal(cell_centres_px(8, 6, 2, 3)[:, 0, 1], [1.0, 4.0])
    c = cell_centres_px(10, 7, 3, 2)
    np.testing.assert_array_equal(c[:, 0, 1], [0.5, 3.0, 5.5])
    np.testing.assert_array_equal(c[0, :, 0], [2.0, 7.0])
    # The pooled mean of the pixel-coordinate ramps is each cell's centroid: the vector starts where its pixels are.
    uu, vv = np.meshgrid(np.arange(10.0), np.arange(7.0))
    pooled = mean_pool(np.stack([uu, vv], axis=-1), 3, 2)
    np.testing.assert_allclose(pooled, [[[2.0, 0.5], [7.0, 0.5]], [[2.0, 3.0], [7.0, 3.0]], [[2.0, 5.5], [7.0, 5.5]]], atol=1e-12)
    # And in the sensor plane (u = +x, v = -y, 0.5 mm / px, centre (4.5, 3)): x = (u - 4.5) / 2 mm, y = -(v - 3) / 2 mm.
    grid = _sensor(SensorPlane(10, 7, 5e-4, "+x", "-y"), 3, 2).grid_points()
    expected = np.array([[[-1.25, 1.25], [1.25, 1.25]], [[-1.25, 0.0], [1.25, 0.0]], [[-1.25, -1.25], [1.25, -1.25]]]) * 1e-3
    np.testing.assert_allclose(grid[..., :2], expected, atol=1e-15)


def test_grid_points_with_swapped_and_negated_axes() -> None:
    """8 x 6 px, 2 x 3 cells (centres u = 1, 3.5, 6; v = 1, 4), axes u = "-y", v = "-x", 2 mm / px: a pixel
    (u, v) sits at x = -(v - 2.5) * 2 mm, y = -(u - 3.5) * 2 mm. The sensing area is 12 mm along x (the 6 rows)
    and 16 mm along y."""
    plane = SensorPlane(8, 6, 2e-3, "-y", "-x")
    grid = _sensor(plane, 2, 3).grid_points()
    expected = np.array([[[3.0, 5.0], [3.0, 0.0], [3.0, -5.0]],
                         [[-3.0, 5.0], [-3.0, 0.0], [-3.0, -5.0]]]) * 1e-3
    np.testing.assert_allclose(grid[..., :2], expected, atol=1e-15)
    np.testing.assert_allclose(plane.size_m, (0.012, 0.016), atol=1e-15)
    # A displacement of one pixel right (du = +1) is 2 mm along -y; one pixel down (dv = +1) is 2 mm along -x.
    np.testing.assert_allclose(plane.pixel_vec_to_sensor(np.array([[1.0, 0.0], [0.0, 1.0]])), [[0.0, -2e-3], [-2e-3, 0.0]], atol=1e-15)
    # u = "+y", v = "+x": the transposed map, x = (v - 2.5) * 2 mm, y = (u - 3.5) * 2 mm.
    np.testing.assert_allclose(_sensor(SensorPlane(8, 6, 2e-3, "+y", "+x"), 2, 3).grid_points()[..., :2], -expected, atol=1e-15)


def test_paper_rig_grid_points_by_hand(paper_geometry) -> None:
    for name in SENSORS:
        got = paper_geometry.sensors[name].grid_points().reshape(-1, 3)
        np.testing.assert_allclose(got, hand_grid_points(), atol=1e-15)


# ----------------------------------------------------------------------------- rotations


@pytest.mark.parametrize(("q", "R"), [
    ((S, 0.0, 0.0, S), [[1, 0, 0], [0, 0, -1], [0, 1, 0]]),  # +90 deg about x: y -> z, z -> -y
    ((0.0, S, 0.0, S), [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]),  # +90 deg about y: z -> x, x -> -z
    ((0.0, 0.0, S, S), [[0, -1, 0], [1, 0, 0], [0, 0, 1]]),  # +90 deg about z: x -> y, y -> -x
    ((0.0, 0.0, 1.0, 0.0), [[-1, 0, 0], [0, -1, 0], [0, 0, 1]]),  # 180 deg about z
    ((0.0, 0.0, -S, S), [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]),  # -90 deg about z
], ids=["x90", "y90", "z90", "z180", "z-90"])
def test_quat_to_matrix_of_known_rotations(q: tuple[float, ...], R: list[list[int]]) -> None:
    np.testing.assert_allclose(quat_to_matrix(q), np.array(R, dtype=float), atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(-np.asarray(q)), np.array(R, dtype=float), atol=1e-15)  # q and -q: one rotation
    assert abs(matrix_to_quat(np.array(R, dtype=float)) @ np.asarray(q)) == pytest.approx(1.0, abs=1e-12)


def test_quat_to_matrix_of_an_arbitrary_axis_angle() -> None:
    for axis, angle in (((1.0, 2.0, 3.0), 0.7), ((-0.3, 0.9, -0.2), 2.9), ((0.0, -1.0, 1.0), -1.2)):
        n = np.asarray(axis) / np.linalg.norm(axis)
        q = (*(n * np.sin(angle / 2)), np.cos(angle / 2))
        R = rodrigues(axis, angle)
        np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-12)
        # The rotation turns a vector orthogonal to the axis by `angle`, counter-clockwise about the axis.
        v = np.cross(n, [1.0, 0.0, 0.0])
        v /= np.linalg.norm(v)
        w = quat_to_matrix(q) @ v
        assert np.isclose(np.dot(v, w), np.cos(angle)) and np.isclose(np.dot(np.cross(v, w), n), np.sin(angle))
        np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-12)


def test_make_transform_of_a_known_pose() -> None:
    """+90 deg about z then 1, 2, 3 m: the child's (1, 0, 0) is the parent's (1, 3, 3), (0, 1, 0) is (0, 2, 3)."""
    expected = np.array([[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0], [0.0, 0.0, 0.0, 1.0]])
    for rotation in ((0.0, 0.0, S, S), [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]):
        T = make_transform(rotation, (1.0, 2.0, 3.0))
        np.testing.assert_allclose(T, expected, atol=1e-15)
        np.testing.assert_allclose(T @ [1.0, 0.0, 0.0, 1.0], [1.0, 3.0, 3.0, 1.0], atol=1e-15)
        np.testing.assert_allclose(T @ [0.0, 1.0, 0.0, 1.0], [0.0, 2.0, 3.0, 1.0], atol=1e-15)


def test_camera_link_to_optical_is_rep_103() -> None:
    """REP 103: camera_link x forward, y left, z up; optical z forward, x right, y down. So the optical axes in
    link coordinates are x_opt = -y_link, y_opt = -z_link, z_opt = +x_link (the columns of R_link_optical)."""
    rep103 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    np.testing.assert_array_equal(R_LINK_OPTICAL, rep103)
    T_link = np.eye(4)
    T_link[:3, 3] = (0.1, 0.2, 0.3)
    T = camera_link_to_optical(T_link)
    np.testing.assert_allclose(T[:3, :3], rep103, atol=0)
    np.testing.assert_allclose(T[:3, 3], (0.1, 0.2, 0.3), atol=0)  # same origin
    # A point 1 m ahead of the lens (optical +z) is 1 m along camera_link +x; one right in the image (optical +x)
    # is to the camera's right (link -y); one down in the image (optical +y) is link -z.
    np.testing.assert_allclose(T @ [0.0, 0.0, 1.0, 1.0], [1.1, 0.2, 0.3, 1.0], atol=1e-15)
    np.testing.assert_allclose(T @ [1.0, 0.0, 0.0, 1.0], [0.1, -0.8, 0.3, 1.0], atol=1e-15)
    np.testing.assert_allclose(T @ [0.0, 1.0, 0.0, 1.0], [0.1, 0.2, -0.7, 1.0], atol=1e-15)
    # On a turned parent the conversion is applied on the right: T_parent_link @ R, by hand for Rz(+90 deg).
    T_turned = np.array([[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0], [0.0, 0.0, 0.0, 1.0]])
    expected = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 2.0], [0.0, -1.0, 0.0, 3.0], [0.0, 0.0, 0.0, 1.0]])
    np.testing.assert_allclose(camera_link_to_optical(T_turned), expected, atol=1e-15)


def test_hand_written_camera_quaternions_are_rotations() -> None:
    """The literal camera mounts used below: unit quaternions (to the file's 6 digits), so the Rodrigues matrices are
    the files' rotations; and the shoulder cameras look down at the workspace (optical z has a negative base z)."""
    for name, c in CAMERAS.items():
        assert abs(np.linalg.norm(c["q"]) - 1.0) < 2e-6, name
        R = quat_by_rodrigues(c["q"])
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        if c["parent"] == "base":
            assert R[2, 2] < -0.3, f"{name} does not look down"


# ----------------------------------------------------------------------------- drawn vectors vs the hand-written rig

TIME_SCALE = 0.35


class _BlankCamera:
    """Stands in for the recorder's camera renderer: these tests read geometry, not camera pixels (the gel images,
    whose shear they do read, are rendered as usual). Saves ~2/3 of the recording time."""

    def __init__(self, model, texture) -> None:
        self._shape = (model.height, model.width, 3)

    def render(self, *args: object, **kwargs: object) -> np.ndarray:
        return np.zeros(self._shape, np.uint8)


@pytest.fixture(scope="module")
def medicine(tmp_path_factory: pytest.TempPathFactory):
    """A medicine (full bottle) recording of the paper rig, ingested, scaled and annotated."""
    from tapvla_convert.cli import main
    from tapvla_convert.synth import synthesize
    from tapvla_convert.synth.truth import GroundTruth

    root = tmp_path_factory.mktemp("independent")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("tapvla_convert.synth.recorder.CameraRenderer", _BlankCamera)
        (rec,) = synthesize(root / "medicine_full_000.mcap", rig_path=PAPER_RIG, tasks=["medicine"], variants=["full"],
                            seed=0, time_scale=TIME_SCALE)
    ws = root / "ws"
    runner = CliRunner()
    for args in (["ingest", str(rec.path), "-c", str(PAPER_RIG), "-w", str(ws)], ["stats", "-w", str(ws)],
                 ["annotate", "-w", str(ws), "--no-preview"]):
        res = runner.invoke(main, args)
        assert res.exit_code == 0, res.output
    return ws, GroundTruth.for_recording(rec.path)


def _carry_frames(gt, t_ns: np.ndarray) -> np.ndarray:
    """Frames while the bottle hangs in the grasp, settled (the phase times of the synthetic plan)."""
    p, t0 = gt.meta["phase_start_s"], gt.meta["t0_ns"]
    t = (np.asarray(t_ns) - t0) / 1e9
    return np.flatnonzero((t > p["lift"] + 0.4 * TIME_SCALE) & (t < p["lower"]))


def _hand_lift(pooled: np.ndarray, alpha: float, clip: float) -> np.ndarray:
    """Pooled shear ``(N, 48, 2)`` (du, dv) px -> sensor-frame vectors ``(N, 48, 3)`` m, by hand: clipped to ``clip``
    px, then u = +x, v = -y (config axes), times alpha, zero along the normal."""
    mag = np.linalg.norm(pooled, axis=-1, keepdims=True)
    s = pooled * np.minimum(1.0, clip / np.maximum(mag, 1e-300))
    return np.stack([s[..., 0] * alpha, -s[..., 1] * alpha, np.zeros(s.shape[:-1])], axis=-1)


def test_drawn_vectors_land_where_the_hand_written_rig_puts_them(medicine) -> None:
    """Every drawn segment of every view over the whole episode against the same segment built by hand: start = the
    hand-written grid point through the hand-written gel pose (DH + literals) and camera (literal intrinsics and
    mounts, plumb_bob written here); end = start + alpha * the pooled shear, lifted with the hand-written axes.
    A gel mount, grid rule, axis map or camera model that differs from the URDF / calibration numbers moves them."""
    from tapvla_convert.annotate import read_segments
    from tapvla_convert.stats import load_stats
    from tapvla_convert.workspace import Workspace

    ws_root, _ = medicine
    ws = Workspace.open(ws_root)
    (eid,) = ws.episodes()
    cols = ws.frames(eid).to_pydict()
    ts = load_stats(ws_root / "stats.json").task("medicine")
    pooled = {s: np.asarray(cols[f"shear.{s}"], dtype=np.float64).reshape(-1, ROWS * COLS, 2) for s in SENSORS}
    start_err, end_err, compared, missing = {}, {}, 0, 0
    for cam in CAMERAS:
        q = np.asarray(cols[f"camera_joint_positions.{cam}"], dtype=np.float64)
        w = np.asarray(cols[f"camera_gripper_width.{cam}"], dtype=np.float64)
        T_cam = hand_camera_poses(cam, q, w)
        gels = hand_gel_poses(q, w)
        starts, ends = [], []
        for s in SENSORS:
            T = gels[s]
            p0 = np.broadcast_to(hand_grid_points(), (len(q), ROWS * COLS, 3))
            p1 = p0 + _hand_lift(pooled[s], ts.alpha_m_per_px, ts.clip_px)
            starts.append(np.einsum("nij,npj->npi", T[:, :3, :3], p0) + T[:, None, :3, 3])
            ends.append(np.einsum("nij,npj->npi", T[:, :3, :3], p1) + T[:, None, :3, 3])
        uv0, f0 = hand_project(cam, T_cam, np.concatenate(starts, axis=1))
        uv1, f1 = hand_project(cam, T_cam, np.concatenate(ends, axis=1))
        width, height = CAMERAS[cam]["size"]
        inside = [(uv[..., 0] > 0.5) & (uv[..., 0] < width - 1.5) & (uv[..., 1] > 0.5) & (uv[..., 1] < height - 1.5) for uv in (uv0, uv1)]
        visible = f0 & f1 & inside[0] & inside[1]  # both ends well inside: the drawn segment is not clipped
        segs = read_segments(ws, eid, cam)
        worst0, worst1 = 0.0, 0.0
        for k in range(len(q)):
            drawn = dict(zip(segs[k].cell.tolist(), zip(segs[k].start, segs[k].end)))
            for cell in np.flatnonzero(visible[k]):
                if cell not in drawn:
                    missing += 1
                    continue
                a, b = drawn[cell]
                worst0 = max(worst0, float(np.linalg.norm(a - uv0[k, cell])))
                worst1 = max(worst1, float(np.linalg.norm(b - uv1[k, cell])))
                compared += 1
        start_err[cam], end_err[cam] = worst0, worst1
    print(f"drawn vs hand-built segments over {compared} segments: max start error (px) "
          f"{ {k: f'{v:.1e}' for k, v in start_err.items()} }, max end error (px) { {k: f'{v:.1e}' for k, v in end_err.items()} }")
    # Measured: ~5e-13 px over all 11520 segments (3 views x 2 gels x 48 cells x 40 frames).
    assert compared > 1000
    assert missing == 0, f"{missing} segments the hand-written rig sees fully inside a view were not drawn"
    assert max(start_err.values()) < 1e-3 and max(end_err.values()) < 1e-3


def test_measured_shear_lifted_with_the_hand_written_mount_points_down(medicine) -> None:
    """Physics, with a mount the recorder and the pipeline do not share: while the full bottle hangs in the grasp,
    the net pooled shear of each gel (what ingest measured on the rendered gel images), turned into the base frame by
    the HAND-WRITTEN gel rotation, points along world gravity (-z). The recorder renders the load in the config's
    gel frame, so a config mount that is not the URDF's (a gel turned about its normal, mirrored, tilted) turns this
    vector away from -z; the pipeline's own lift would rotate it back and hide the error."""
    from tapvla_convert.workspace import Workspace

    ws_root, gt = medicine
    ws = Workspace.open(ws_root)
    (eid,) = ws.episodes()
    cols = ws.frames(eid).to_pydict()
    carry = _carry_frames(gt, cols["timestamp_ns"])
    assert carry.size >= 5
    q = np.asarray(cols["joint_positions"], dtype=np.float64)[carry]
    w = np.asarray(cols["gripper_width"], dtype=np.float64)[carry]
    gels = hand_gel_poses(q, w)
    cosines = {}
    for s in SENSORS:
        pooled = np.asarray(cols[f"shear.{s}"], dtype=np.float64).reshape(-1, ROWS * COLS, 2)[carry]
        net = _hand_lift(pooled, 1.0, np.inf).sum(axis=1)  # (N, 3) sensor frame, the sum over the cells
        world = np.einsum("nij,nj->ni", gels[s][:, :3, :3], net)
        assert np.all(np.linalg.norm(world, axis=1) > 10.0), f"{s}: no measurable load while carrying"
        cos = -world[:, 2] / np.linalg.norm(world, axis=1)
        cosines[s] = (float(cos.mean()), float(cos.min()))
    print("cosine of the hand-lifted net shear with world gravity (mean, min) over the carry:",
          {k: tuple(round(x, 4) for x in v) for k, v in cosines.items()})
    # Measured: mean 1.0000, min 0.9999 per gel. A gel turned by 10 deg about its normal would give 0.985.
    assert min(v[0] for v in cosines.values()) >= 0.99
    assert min(v[1] for v in cosines.values()) >= 0.95


def test_drawn_vectors_follow_gravity_projected_with_the_hand_written_rig(medicine) -> None:
    """The drawn vectors in each view against the image direction of world gravity (-z, 5 mm) at the gel point,
    where gel point and projection come from the hand-written gel pose and camera model. (On its own this check
    cannot see a gel turned about its normal in the config -- the recorder renders, and the pipeline lifts, with
    the same turn -- which the two tests above catch; it sees a pipeline that lifts or projects differently from
    the way the recorder rendered.)"""
    from tapvla_convert.annotate import read_segments
    from tapvla_convert.workspace import Workspace

    ws_root, gt = medicine
    ws = Workspace.open(ws_root)
    (eid,) = ws.episodes()
    cols = ws.frames(eid).to_pydict()
    carry = _carry_frames(gt, cols["timestamp_ns"])
    cosines = {}
    for cam in CAMERAS:
        q = np.asarray(cols[f"camera_joint_positions.{cam}"], dtype=np.float64)[carry]
        w = np.asarray(cols[f"camera_gripper_width.{cam}"], dtype=np.float64)[carry]
        T_cam = hand_camera_poses(cam, q, w)
        gels = hand_gel_poses(q, w)
        pts = hand_grid_points()
        segs = read_segments(ws, eid, cam)
        vals = []
        for n, k in enumerate(carry):
            s = segs[int(k)]
            for a, b, cell in zip(s.start, s.end, s.cell):
                d = b - a
                if np.linalg.norm(d) < 0.5:
                    continue
                T = gels[SENSORS[cell // (ROWS * COLS)]][n]
                p = T[:3, :3] @ pts[cell % (ROWS * COLS)] + T[:3, 3]
                uv, front = hand_project(cam, T_cam[n:n + 1], np.stack([p, p - [0.0, 0.0, 0.005]])[None])
                assert front.all()
                g = uv[0, 1] - uv[0, 0]
                vals.append(float(d @ g / (np.linalg.norm(d) * np.linalg.norm(g))))
        assert len(vals) > 20, f"{cam}: too few drawn vectors during the carry"
        cosines[cam] = float(np.mean(vals))
    print("mean cosine of drawn vectors with gravity projected by the hand-written rig:", {k: round(v, 4) for k, v in cosines.items()})
    # Measured: 0.9997 / 0.9982 / 0.9995 (left shoulder / right shoulder / wrist).
    assert min(cosines.values()) >= 0.98

"""Independent reference kinematics of the Franka Panda + hand + GelSight frames (plain numpy).

Written from the published modified (Craig) DH table, not from the project's URDF, so the
URDF and the pytorch-kinematics path can be checked against it. Test helper only (the
bench imports it too); not part of the package.

Modified DH: T_{i-1,i} = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i).
"""

from __future__ import annotations

import numpy as np

A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088])
D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0])
ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2])
FLANGE_D = 0.107
HAND_YAW = -np.pi / 4
TCP_Z = 0.1034
FINGER_Z = 0.0584
GEL_Z = 0.045  # gel surface centre along the finger (hand) z

#: Official Panda joint position limits (rad), joints 1..7.
LIMITS = np.array([
    [-2.8973, 2.8973], [-1.7628, 1.7628], [-2.8973, 2.8973], [-3.0718, -0.0698],
    [-2.8973, 2.8973], [-0.0175, 3.7525], [-2.8973, 2.8973],
])

# Gel frames in the hand frame, from the sensor-frame convention (columns = sensor x, y, z):
# left: x = hand x, y = hand z, z = -hand y (towards the right finger); right is mirrored.
R_HAND_LEFT_GEL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
R_HAND_RIGHT_GEL = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])

LINKS = ("panda_link8", "panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger",
         "left_gelsight", "right_gelsight")


def _mdh(a: np.ndarray, d: np.ndarray, alpha: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Modified-DH link transforms, broadcast over the leading axes of the inputs -> (..., 4, 4)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    shape = np.broadcast_shapes(np.shape(a), np.shape(theta))
    T = np.zeros(shape + (4, 4))
    T[..., 0, 0], T[..., 0, 1], T[..., 0, 2], T[..., 0, 3] = ct, -st, 0.0, a
    T[..., 1, 0], T[..., 1, 1], T[..., 1, 2], T[..., 1, 3] = st * ca, ct * ca, -sa, -sa * d
    T[..., 2, 0], T[..., 2, 1], T[..., 2, 2], T[..., 2, 3] = st * sa, ct * sa, ca, ca * d
    T[..., 3, 3] = 1.0
    return T


def _trans(x: float, y: np.ndarray | float, z: float) -> np.ndarray:
    y = np.asarray(y, dtype=np.float64)
    T = np.zeros(y.shape + (4, 4))
    T[..., :3, :3] = np.eye(3)
    T[..., 0, 3], T[..., 1, 3], T[..., 2, 3], T[..., 3, 3] = x, y, z, 1.0
    return T


def _pose(R: np.ndarray, p: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return _pose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), (0.0, 0.0, 0.0))


def _tool_frames(T_flange: np.ndarray, width: np.ndarray) -> dict[str, np.ndarray]:
    """Hand, TCP, fingers and gels from the flange pose (..., 4, 4) and gripper width (...)."""
    T_hand = T_flange @ _rot_z(HAND_YAW)
    half = np.asarray(width, dtype=np.float64) / 2.0  # each finger moves half the width
    T_left = T_hand @ _trans(0.0, half, FINGER_Z)
    T_right = T_hand @ _trans(0.0, -half, FINGER_Z)
    # Gel frames relative to the finger frames (the fingers are not rotated w.r.t. the hand).
    return {
        "panda_link8": T_flange,
        "panda_hand": T_hand,
        "panda_hand_tcp": T_hand @ _trans(0.0, 0.0, TCP_Z),
        "panda_leftfinger": T_left,
        "panda_rightfinger": T_right,
        "left_gelsight": T_left @ _pose(R_HAND_LEFT_GEL, (0.0, 0.0, GEL_Z)),
        "right_gelsight": T_right @ _pose(R_HAND_RIGHT_GEL, (0.0, 0.0, GEL_Z)),
    }


def fk_one(q: np.ndarray, width: float) -> dict[str, np.ndarray]:
    """One configuration: q (7,), width in metres -> {link: (4, 4)}. Plain per-joint loop."""
    T = np.eye(4)
    for i in range(7):
        T = T @ _mdh(A[i], D[i], ALPHA[i], q[i])
    T = T @ _mdh(0.0, FLANGE_D, 0.0, 0.0)
    return _tool_frames(T, width)


def fk_batch(q: np.ndarray, width: np.ndarray) -> dict[str, np.ndarray]:
    """Many configurations at once: q (N, 7), width (N,) -> {link: (N, 4, 4)}."""
    q = np.asarray(q, dtype=np.float64)
    Ts = _mdh(A, D, ALPHA, q)  # (N, 7, 4, 4)
    T = Ts[:, 0]
    for i in range(1, 7):
        T = T @ Ts[:, i]
    T = T @ _mdh(0.0, FLANGE_D, 0.0, 0.0)
    return _tool_frames(T, np.broadcast_to(width, (q.shape[0],)))


def random_configs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` uniform joint configurations within the official limits and widths in [0, 0.08]."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(LIMITS[:, 0], LIMITS[:, 1], size=(n, 7))
    return q, rng.uniform(0.0, 0.08, size=n)

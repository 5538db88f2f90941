"""Inverse kinematics for planning synthetic trajectories (damped least squares).

Only the synthetic recorder needs IK: it plans Cartesian waypoints for the gripper and
turns them into joint configurations of the real kinematic model.
"""

from __future__ import annotations

import numpy as np

from tapvla_convert.errors import TapvlaError
from tapvla_convert.geometry.kinematics import RobotKinematics


def _rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (world frame) that rotates ``R`` onto ``R_target``."""
    Re = R_target @ R.T
    angle = np.arccos(np.clip((np.trace(Re) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])
    s = np.linalg.norm(axis)
    if s < 1e-9:  # angle near pi: take the axis from the symmetric part
        w, v = np.linalg.eigh((Re + np.eye(3)) / 2.0)
        return v[:, -1] * angle
    return axis / s * angle


def solve_ik(kin: RobotKinematics, link: str, T_target: np.ndarray, q_seed: np.ndarray,
             iterations: int = 200, tol: float = 1e-7) -> np.ndarray:
    """Joint configuration that puts ``link`` at ``T_target`` (4x4 in the base frame), near ``q_seed``.

    The Jacobian comes from finite differences of the batched FK (one call per step).
    Raises if it does not converge: the synthetic planner only asks for reachable poses.
    """
    q = np.asarray(q_seed, dtype=np.float64).copy()
    limits = kin.joint_limits
    lo, hi = limits[:, 0] + 1e-3, limits[:, 1] - 1e-3
    n = q.size
    eps = 1e-6
    for _ in range(iterations):
        batch = np.repeat(q[None, :], n + 1, axis=0)
        batch[1:] += np.eye(n) * eps
        T = kin.fk(batch, links=[link])[link]
        err = np.concatenate([T_target[:3, 3] - T[0, :3, 3], _rotation_error(T_target[:3, :3], T[0, :3, :3])])
        if np.linalg.norm(err) < tol:
            return q
        J = np.zeros((6, n))
        J[:3] = ((T[1:, :3, 3] - T[0, :3, 3]) / eps).T
        for j in range(n):
            J[3:, j] = _rotation_error(T[j + 1, :3, :3], T[0, :3, :3]) / eps
        damping = 1e-4
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        # Pull gently towards the seed in the null space, so the elbow stays where a teleoperator keeps it.
        null = np.eye(n) - np.linalg.pinv(J) @ J
        dq += null @ (0.05 * (q_seed - q))
        q = np.clip(q + dq, lo, hi)
    raise TapvlaError(f"inverse kinematics for {link} did not converge (residual {np.linalg.norm(err):.2e})")

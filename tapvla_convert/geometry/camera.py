"""Pinhole cameras with lens distortion: projection of 3D points and back-projected rays.

Camera frames are optical frames (z forward, x right, y down). Distortion models are
ROS's: ``plumb_bob`` (k1, k2, p1, p2, k3) and ``rational_polynomial`` (k1..k6 with the
denominator), the same formulas OpenCV's ``projectPoints`` uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from tapvla_convert.errors import CalibrationError
from tapvla_convert.geometry.transforms import invert_transform

#: Points closer than this along the optical axis are treated as behind the camera.
MIN_DEPTH_M = 1e-3


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics ``K``, distortion ``D`` and image size of one calibrated camera."""

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    model: str = "plumb_bob"

    def __post_init__(self) -> None:
        if self.model not in ("plumb_bob", "rational_polynomial"):
            raise CalibrationError(f"distortion model {self.model!r} is not supported; use plumb_bob or rational_polynomial")
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "D", self._full_coeffs(np.asarray(self.D, dtype=np.float64).ravel()))

    def _full_coeffs(self, d: np.ndarray) -> np.ndarray:
        n = 5 if self.model == "plumb_bob" else 8
        if d.size > n:
            raise CalibrationError(f"{self.model} takes at most {n} distortion coefficients, got {d.size}")
        return np.concatenate([d, np.zeros(n - d.size)])

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points ``(..., 3)`` in the camera frame -> pixels ``(..., 2)`` and an in-front mask ``(...)``.

        Pixels of points behind the camera are NaN.
        """
        p = np.asarray(points_cam, dtype=np.float64)
        z = p[..., 2]
        front = z > MIN_DEPTH_M
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(front, p[..., 0] / z, np.nan)
            y = np.where(front, p[..., 1] / z, np.nan)
        k1, k2, p1, p2, k3 = self.D[:5]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if self.model == "rational_polynomial":
            k4, k5, k6 = self.D[5:8]
            radial = radial / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        K = self.K
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        return np.stack([u, v], axis=-1), front

    def project_world(self, points_world: np.ndarray, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points ``(..., 3)`` seen from a camera at ``T_world_cam`` (one 4x4 or ``(..., 4, 4)``)."""
        T_cam_world = invert_transform(np.asarray(T_world_cam, dtype=np.float64))
        p = np.asarray(points_world, dtype=np.float64)
        cam = np.einsum("...ij,...j->...i", T_cam_world[..., :3, :3], p) + T_cam_world[..., :3, 3]
        return self.project(cam)

    def pixel_rays(self) -> np.ndarray:
        """Unit-depth rays ``(H, W, 3)`` (x, y, 1) in the camera frame through every pixel centre, distortion undone."""
        uu, vv = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        pts = np.stack([uu.ravel(), vv.ravel()], axis=-1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        und = cv2.undistortPoints(pts, self.K, self.D, criteria=crit).reshape(self.height, self.width, 2)
        return np.concatenate([und, np.ones((self.height, self.width, 1))], axis=-1)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Mask of pixels ``(..., 2)`` inside the image (pixel centres at integers)."""
        u, v = uv[..., 0], uv[..., 1]
        with np.errstate(invalid="ignore"):
            return (u >= -0.5 - margin) & (u <= self.width - 0.5 + margin) & (v >= -0.5 - margin) & (v <= self.height - 0.5 + margin)


"""The plane of a tactile sensor's gel and the map between its image and that plane.

Sensor frame (gel surface frame): origin at the centre of the sensing area on the gel
surface, z the outward normal (towards the grasped object), x and y in the plane.
The tactile image's column axis ``u`` and row axis ``v`` each run along one sensor
axis with a sign (``"+x"``, ``"-y"``, ...), as the rig calibration says.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tapvla_convert.errors import ConfigError

_AXES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0)}


@dataclass(frozen=True)
class SensorPlane:
    """Tactile image size, pixel pitch on the gel and the image-axis -> sensor-axis map."""

    width_px: int
    height_px: int
    m_per_px: float
    u_axis: str = "+x"
    v_axis: str = "-y"

    def __post_init__(self) -> None:
        if self.u_axis not in _AXES or self.v_axis not in _AXES:
            raise ConfigError(f"tactile image axes must be one of {sorted(_AXES)}, got u={self.u_axis!r} v={self.v_axis!r}")
        if _AXES[self.u_axis][0] == _AXES[self.v_axis][0]:
            raise ConfigError(f"tactile image axes u={self.u_axis!r} and v={self.v_axis!r} name the same sensor axis")

    @property
    def matrix(self) -> np.ndarray:
        """2x2 ``A`` with ``[x, y] = A @ [du, dv] * m_per_px`` for a displacement in pixels."""
        a = np.zeros((2, 2))
        for col, name in enumerate((self.u_axis, self.v_axis)):
            row, sign = _AXES[name]
            a[row, col] = sign
        return a

    def pixel_vec_to_sensor(self, vec_px: np.ndarray) -> np.ndarray:
        """Displacements ``(..., 2)`` in image pixels (du, dv) -> sensor plane metres (dx, dy)."""
        return np.asarray(vec_px, dtype=np.float64) @ self.matrix.T * self.m_per_px

    def sensor_vec_to_pixel(self, vec_m: np.ndarray) -> np.ndarray:
        """Displacements ``(..., 2)`` in sensor metres (dx, dy) -> image pixels (du, dv)."""
        return np.asarray(vec_m, dtype=np.float64) @ self.matrix / self.m_per_px  # A is orthogonal

    def pixel_to_sensor(self, uv: np.ndarray) -> np.ndarray:
        """Pixel positions ``(..., 2)`` (pixel centres at integers) -> sensor-plane points in metres."""
        centre = np.array([(self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0])
        return self.pixel_vec_to_sensor(np.asarray(uv, dtype=np.float64) - centre)

    def sensor_to_pixel(self, xy_m: np.ndarray) -> np.ndarray:
        """Sensor-plane points ``(..., 2)`` in metres -> pixel positions."""
        centre = np.array([(self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0])
        return self.sensor_vec_to_pixel(xy_m) + centre

    @property
    def size_m(self) -> tuple[float, float]:
        """Sensing area (extent along sensor x, extent along sensor y) in metres."""
        extent_u = self.width_px * self.m_per_px
        extent_v = self.height_px * self.m_per_px
        return (extent_u, extent_v) if _AXES[self.u_axis][0] == 0 else (extent_v, extent_u)


def pool_cells(size: int, cells: int) -> np.ndarray:
    """Edges of ``cells`` near-equal integer intervals tiling ``range(size)`` (no padding)."""
    if not 1 <= cells <= size:
        raise ConfigError(f"a pooling grid of {cells} cells does not fit {size} pixels")
    return np.round(np.linspace(0, size, cells + 1)).astype(int)


def mean_pool(field: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Mean of ``field`` (H, W, C) over a ``rows x cols`` grid of cells that tile it.

    Cells are integer pixel ranges; when H or W is not a multiple of the grid the cells
    differ by at most one pixel, and each is averaged over its own real pixels.
    """
    h, w = field.shape[:2]
    if h % rows == 0 and w % cols == 0 and field.ndim == 3 and field.shape[2] <= 4 and field.dtype == np.float32:
        # Equal cells of a float32 field (the optical flow): OpenCV's area resize by an integer factor is the
        # block mean to float32 precision (~1e-8 px), 25x faster than numpy; float64 fields take the exact path.
        return cv2.resize(field, (cols, rows), interpolation=cv2.INTER_AREA).astype(np.float64).reshape(rows, cols, -1)
    if h % rows == 0 and w % cols == 0:
        cells = np.asarray(field, dtype=np.float64).reshape((rows, h // rows, cols, w // cols) + field.shape[2:])
        return cells.mean(axis=(1, 3))
    re, ce = pool_cells(h, rows), pool_cells(w, cols)
    # Sum with a cumulative table so pooling is O(HW) whatever the grid.
    integral = np.zeros((h + 1, w + 1) + field.shape[2:], dtype=np.float64)
    integral[1:, 1:] = np.cumsum(np.cumsum(field, axis=0, dtype=np.float64), axis=1)
    sums = integral[re[1:]][:, ce[1:]] - integral[re[:-1]][:, ce[1:]] - integral[re[1:]][:, ce[:-1]] + integral[re[:-1]][:, ce[:-1]]
    counts = np.outer(np.diff(re), np.diff(ce)).reshape((rows, cols) + (1,) * (field.ndim - 2))
    return sums / counts


def cell_centres_px(width_px: int, height_px: int, rows: int, cols: int) -> np.ndarray:
    """Pixel centre ``(rows, cols, 2)`` (u, v) of each pooling cell: where its vector starts."""
    re, ce = pool_cells(height_px, rows), pool_cells(width_px, cols)
    v = (re[:-1] + re[1:] - 1) / 2.0
    u = (ce[:-1] + ce[1:] - 1) / 2.0
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], axis=-1)

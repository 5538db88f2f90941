"""Tangential displacement of the gel surface under a contact load, in the sensor plane.

A load is a smooth field centred on the contact patch, weighted by the gaussian
``w(p) = exp(-|p - c|^2 / (2 r^2))`` (``c`` the patch centre, ``r`` its radius):

* shear:   ``d = s * w``                                  (``s`` the shear at the centre)
* twist:   ``d = (R(theta * w) - I) (p - c)``             (rotation about the normal, + = CCW about +z)
* squeeze: ``d = k * w * (p - c)``                        (radial spreading from normal pressure)

Several loads add (their fields sum). Fields are functions of the REST position ``p``;
the gel point at rest at ``p`` is seen at ``p + d(p)``.

Invertibility: ``p -> p + d(p)`` is a bijection of the plane when ``d`` is a contraction,
i.e. its Lipschitz constant ``L < 1`` (then ``p = q - d(p)`` has exactly one solution,
which fixed-point iteration finds, the error shrinking by ``L`` per step). With
``max|grad w| = e^(-1/2) / r`` and ``max |p - c| |grad w| = 2/e``, each term is bounded by

* shear:   ``L <= |s| e^(-1/2) / r``
* twist:   ``L <= |theta| (1 + 2/e)``
* squeeze: ``L <= |k|``   (eigenvalues ``k w`` and ``k w (1 - |p-c|^2 / r^2)``)

and the bound of a sum of loads is the sum of the bounds (:func:`strain_bound`). The
bound is scale-free (metres per metre = pixels per pixel), so it holds in the image too.
:func:`displacement_m` refuses loads whose bound reaches :data:`MAX_STRAIN`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tapvla_convert.errors import ConfigError
from tapvla_convert.geometry.sensor import SensorPlane

# Below 1 with a margin so the inverse map's fixed-point iteration converges quickly.
MAX_STRAIN = 0.9


@dataclass(frozen=True)
class ContactLoad:
    """One contact patch on the gel and the tangential field it causes."""

    centre_m: tuple[float, float] = (0.0, 0.0)  # contact patch centre on the gel, sensor x, y
    radius_m: float = 0.004  # patch size (gaussian sigma of the tangential field)
    shear_m: tuple[float, float] = (0.0, 0.0)  # tangential displacement at the patch centre
    twist_rad: float = 0.0  # in-plane rotation of the patch about the normal (+ = CCW about +z)
    squeeze: float = 0.0  # radial spreading from normal pressure (strain-like, e.g. 0.02)

    def __post_init__(self) -> None:
        # Tuples of floats keep loads hashable and comparable whatever sequence was given.
        for name in ("centre_m", "shear_m"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        if len(self.centre_m) != 2 or len(self.shear_m) != 2:
            raise ConfigError(f"contact load centre_m and shear_m need 2 values (sensor x, y): {self}")
        values = (*self.centre_m, self.radius_m, *self.shear_m, self.twist_rad, self.squeeze)
        if not all(math.isfinite(v) for v in values):
            raise ConfigError(f"contact load has a non-finite value: {self}")
        if self.radius_m <= 0.0:
            raise ConfigError(f"contact load radius_m must be > 0, got {self.radius_m}")

    def __add__(self, other: ContactLoad | Sequence[ContactLoad]) -> tuple[ContactLoad, ...]:
        """``a + b`` is the superposition of both fields, as a tuple of loads."""
        return (self, *_as_loads(other))

    def __radd__(self, other: Sequence[ContactLoad]) -> tuple[ContactLoad, ...]:
        return (*_as_loads(other), self)


Loads = ContactLoad | Sequence[ContactLoad]


def _as_loads(loads: Loads) -> tuple[ContactLoad, ...]:
    return (loads,) if isinstance(loads, ContactLoad) else tuple(loads)


def strain_bound(loads: Loads) -> float:
    """Upper bound on the Lipschitz constant of the summed field (see the module doc)."""
    total = 0.0
    for ld in _as_loads(loads):
        total += math.hypot(*ld.shear_m) * math.exp(-0.5) / ld.radius_m
        total += abs(ld.twist_rad) * (1.0 + 2.0 / math.e)
        total += abs(ld.squeeze)
    return total


def _add_load_m(ld: ContactLoad, x: np.ndarray, y: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> None:
    """Add one load's field at points (x, y) to (dx, dy), in place (contiguous arrays: fast)."""
    rx = x - ld.centre_m[0]
    ry = y - ld.centre_m[1]
    w = np.exp((rx * rx + ry * ry) * (-0.5 / ld.radius_m**2))
    # Twist and squeeze both act on (p - c): d = [[a, -b], [b, a]] (p - c) + shear * w.
    a = ld.squeeze * w if ld.squeeze else None
    b = None
    if ld.twist_rad:
        ang = ld.twist_rad * w
        b = np.sin(ang)
        half = np.sin(0.5 * ang)
        cos_m1 = -2.0 * half * half  # cos(ang) - 1 without cancellation for small angles
        a = cos_m1 if a is None else a + cos_m1
    if a is not None:
        dx += a * rx
        dy += a * ry
    if b is not None:
        dx -= b * ry
        dy += b * rx
    if ld.shear_m[0]:
        dx += ld.shear_m[0] * w
    if ld.shear_m[1]:
        dy += ld.shear_m[1] * w


def _field_m(loads: Loads, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Summed field (dx, dy) at points (x, y) in metres; refuses non-invertible loads."""
    loads = _as_loads(loads)
    bound = strain_bound(loads)
    if bound >= MAX_STRAIN:
        raise ConfigError(
            f"contact loads strain the gel too much to stay invertible (bound {bound:.2f} >= {MAX_STRAIN}); "
            "reduce shear/radius, twist or squeeze"
        )
    dx, dy = np.zeros_like(x), np.zeros_like(x)
    for ld in loads:
        _add_load_m(ld, x, y, dx, dy)
    return dx, dy


def _components(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(pts, dtype=np.float64)
    if pts.shape[-1:] != (2,):
        raise ValueError(f"points must have shape (..., 2), got {pts.shape}")
    return np.ascontiguousarray(pts[..., 0]), np.ascontiguousarray(pts[..., 1])


def displacement_m(load: Loads, xy_m: np.ndarray) -> np.ndarray:
    """Rest points ``(..., 2)`` in sensor metres -> displacement ``(..., 2)`` in metres.

    ``load`` is one load or a sequence of them (their fields sum; empty = no displacement).
    """
    return np.stack(_field_m(load, *_components(xy_m)), axis=-1)


def displacement_px(load: Loads, plane: SensorPlane, uv: np.ndarray) -> np.ndarray:
    """Rest pixel positions ``(..., 2)`` (u, v) -> pixel displacement (du, dv).

    Goes through the sensor plane, so the image axes follow ``plane``'s axis map.
    """
    u, v = _components(uv)
    # The plane's maps are affine: read them off the plane once, then apply per component.
    origin = plane.pixel_to_sensor(np.zeros(2))
    to_m = plane.pixel_vec_to_sensor(np.eye(2))  # row i: sensor vector of pixel axis i
    to_px = plane.sensor_vec_to_pixel(np.eye(2))  # row i: pixel vector of sensor axis i
    x = origin[0] + to_m[0, 0] * u + to_m[1, 0] * v
    y = origin[1] + to_m[0, 1] * u + to_m[1, 1] * v
    dx, dy = _field_m(load, x, y)
    return np.stack([to_px[0, 0] * dx + to_px[1, 0] * dy, to_px[0, 1] * dx + to_px[1, 1] * dy], axis=-1)


def dense_displacement_px(load: Loads, plane: SensorPlane) -> np.ndarray:
    """Pixel displacement ``(H, W, 2)`` of the gel point at rest at every pixel centre."""
    uu, vv = np.meshgrid(np.arange(plane.width_px, dtype=np.float64), np.arange(plane.height_px, dtype=np.float64))
    return displacement_px(load, plane, np.stack([uu, vv], axis=-1))

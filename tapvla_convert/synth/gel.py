"""Synthetic GelSight-style marker gel images.

The rest gel ``I_0`` is defined analytically on REST coordinates: a lattice of dark
soft-edged dots (printed markers) on the gel. A load moves the gel point at rest at
``p`` to ``q = p + d(p)``, so the frame is ``I_t(q) = I_0(p)``; the renderer solves
``p = q - d(p)`` per output pixel by fixed-point iteration to a residual below
``tol`` (``d`` must be a contraction, see :mod:`.contact`). The lights are fixed to the
sensor, so illumination is a function of the output pixel ``q``. Defaults were fitted
to a real GelSight Mini frame (bluish gel, pink-lit centre, dark corners).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np

from tapvla_convert.errors import ConfigError
from tapvla_convert.synth.contact import MAX_STRAIN

_CIRCLE_SAMPLES = 32  # samples of a dot's rim when bounding where it moves

DisplacementPx = Callable[[np.ndarray], np.ndarray]  # rest (..., 2) pixels -> (..., 2) pixel displacement


@dataclass(frozen=True)
class GelAppearance:
    """How the marker gel looks: lattice, dots, lighting and sensor noise."""

    spacing_px: float = 30.5  # lattice pitch of the markers
    dot_radius_px: float = 5.0  # radius where the dot's darkness is half
    dot_edge_px: float = 2.6  # width of the soft edge (darkness 1 -> 0); the real Mini's dots are blurred
    lattice_offset_px: tuple[float, float] = (27.0, 1.5)  # one lattice node (u, v); like the real Mini
    lattice_angle_rad: float = 0.0  # in-plane rotation of the lattice rows against the image rows
    dot_darkness: float = 0.75  # fraction of the light a dot's core absorbs
    tint_bgr: tuple[float, float, float] = (157.0, 120.0, 116.0)  # gel colour at the image centre
    # Illumination = tint * exp(gx * x + gy * y - vignetting * (x^2 + y^2)), x, y in [-1, 1]
    # across the image (x right, y down); per channel, so the lit colour drifts like the real gel.
    gradient_x_bgr: tuple[float, float, float] = (0.0, -0.025, -0.05)
    gradient_y_bgr: tuple[float, float, float] = (-0.17, 0.025, 0.78)
    vignetting_bgr: tuple[float, float, float] = (0.49, 0.33, 1.04)
    noise_sigma: float = 1.5  # additive gaussian sensor noise, grey levels

    def __post_init__(self) -> None:
        # Tuples of floats keep the appearance hashable (the illumination is cached on it).
        for name in ("lattice_offset_px", "tint_bgr", "gradient_x_bgr", "gradient_y_bgr", "vignetting_bgr"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        if self.spacing_px <= 2.0 * (self.dot_radius_px + self.dot_edge_px):
            raise ConfigError(
                f"gel markers overlap: spacing {self.spacing_px} px <= 2 * (radius {self.dot_radius_px} + edge {self.dot_edge_px})"
            )
        if self.dot_radius_px <= 0.5 * self.dot_edge_px or self.dot_edge_px <= 0.0:
            raise ConfigError(f"gel dot radius {self.dot_radius_px} / edge {self.dot_edge_px} px must be > 0 and radius > edge / 2")
        if not 0.0 <= self.dot_darkness <= 1.0 or self.noise_sigma < 0.0:
            raise ConfigError(f"gel dot_darkness must be in [0, 1] and noise_sigma >= 0, got {self.dot_darkness}, {self.noise_sigma}")

    @classmethod
    def varied(cls, rng: np.random.Generator) -> GelAppearance:
        """The default look with a small per-recording change of lattice, lighting and noise."""
        base = cls()

        def jitter(values: tuple[float, ...], sd: float) -> Any:
            return tuple(float(v) for v in np.asarray(values) + rng.normal(0.0, sd, len(values)))

        def scale(values: tuple[float, ...], rel: np.ndarray) -> Any:
            return tuple(float(v) for v in np.asarray(values) * (1.0 + rel))

        return replace(
            base,
            spacing_px=base.spacing_px * (1.0 + rng.uniform(-0.01, 0.01)),
            dot_radius_px=base.dot_radius_px + rng.uniform(-0.3, 0.3),
            lattice_offset_px=jitter(base.lattice_offset_px, 2.0),
            lattice_angle_rad=rng.uniform(-0.015, 0.015),
            dot_darkness=base.dot_darkness + rng.uniform(-0.05, 0.05),
            tint_bgr=scale(base.tint_bgr, rng.normal(0.0, 0.04, 3)),
            gradient_x_bgr=jitter(base.gradient_x_bgr, 0.05),
            gradient_y_bgr=jitter(base.gradient_y_bgr, 0.05),
            vignetting_bgr=scale(base.vignetting_bgr, rng.uniform(-0.15, 0.15, 3)),
            noise_sigma=rng.uniform(1.0, 2.0),
        )


def _lattice_frame(app: GelAppearance) -> tuple[np.ndarray, np.ndarray]:
    """Origin and 2x2 matrix whose columns are the lattice's two step vectors (pixels)."""
    c, s = np.cos(app.lattice_angle_rad), np.sin(app.lattice_angle_rad)
    return np.asarray(app.lattice_offset_px, dtype=np.float64), app.spacing_px * np.array([[c, -s], [s, c]])


def _lattice_nodes(app: GelAppearance, u_lo: float, v_lo: float, u_hi: float, v_hi: float) -> np.ndarray:
    """Lattice nodes ``(M, 2)`` inside the box ``[u_lo, u_hi) x [v_lo, v_hi)``, row-major (by v, then u)."""
    origin, basis = _lattice_frame(app)
    corners = np.array([[u_lo, v_lo], [u_hi, v_lo], [u_lo, v_hi], [u_hi, v_hi]])
    ij = (corners - origin) @ np.linalg.inv(basis).T  # lattice coordinates of the box corners
    lo, hi = np.floor(ij.min(axis=0)) - 1, np.ceil(ij.max(axis=0)) + 1
    ii, jj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    nodes = origin + np.stack([ii.ravel(), jj.ravel()], axis=-1) @ basis.T
    inside = (nodes[:, 0] >= u_lo) & (nodes[:, 0] < u_hi) & (nodes[:, 1] >= v_lo) & (nodes[:, 1] < v_hi)
    nodes = nodes[inside]
    return nodes[np.lexsort((nodes[:, 0], nodes[:, 1]))]


def marker_centres_px(app: GelAppearance, width: int, height: int) -> np.ndarray:
    """Rest centres ``(M, 2)`` (u, v) of the markers whose centre lies inside the image, row-major."""
    return _lattice_nodes(app, -0.5, -0.5, width - 0.5, height - 0.5)


def marker_darkness(app: GelAppearance, rest_px: np.ndarray) -> np.ndarray:
    """Darkness in [0, 1] of the rest gel at rest positions ``(..., 2)``: 1 inside a dot, 0 between.

    Dots never overlap (checked in GelAppearance), so only the nearest lattice node
    matters: O(1) per point whatever the number of markers.
    """
    pts = np.asarray(rest_px, dtype=np.float64)
    origin, basis = _lattice_frame(app)
    inv = np.linalg.inv(basis)
    x, y = pts[..., 0] - origin[0], pts[..., 1] - origin[1]
    # Lattice coordinates, then the offset to the nearest node (component-wise: fast).
    ti = inv[0, 0] * x + inv[0, 1] * y
    tj = inv[1, 0] * x + inv[1, 1] * y
    ti -= np.rint(ti)
    tj -= np.rint(tj)
    r = np.sqrt(ti * ti + tj * tj) * app.spacing_px  # distance to the nearest centre
    # Smoothstep over [R - e/2, R + e/2]: a soft edge with compact support.
    s = np.clip((app.dot_radius_px + 0.5 * app.dot_edge_px - r) * (1.0 / app.dot_edge_px), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


@lru_cache(maxsize=16)
def _pixel_grid(width: int, height: int) -> np.ndarray:
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    grid = np.stack([uu, vv], axis=-1)
    grid.flags.writeable = False  # shared between calls
    return grid


@lru_cache(maxsize=16)
def _illumination(app: GelAppearance, width: int, height: int) -> np.ndarray:
    x = (np.arange(width) - (width - 1) / 2.0) / max((width - 1) / 2.0, 1.0)
    y = (np.arange(height) - (height - 1) / 2.0) / max((height - 1) / 2.0, 1.0)
    xx, yy = np.meshgrid(x, y)
    r2 = xx * xx + yy * yy
    chans = [
        t * np.exp(gx * xx + gy * yy - v * r2)
        for t, gx, gy, v in zip(app.tint_bgr, app.gradient_x_bgr, app.gradient_y_bgr, app.vignetting_bgr, strict=True)
    ]
    light = np.stack(chans, axis=-1).astype(np.float32)
    light.flags.writeable = False
    return light


def illumination_bgr(app: GelAppearance, width: int, height: int) -> np.ndarray:
    """Gel brightness ``(H, W, 3)`` float32 BGR without markers or noise (fixed lights)."""
    return _illumination(app, width, height).copy()


def inverse_map_px(
    disp_px: DisplacementPx, q: np.ndarray, tol: float = 1e-4, max_iter: int = 100
) -> tuple[np.ndarray, float, int]:
    """Solve ``p + d(p) = q`` for rest positions ``p`` by fixed-point iteration ``p <- q - d(p)``.

    Returns ``(p, max residual |p + d(p) - q| in px, number of d evaluations)``. Each step
    shrinks the error by d's Lipschitz constant, so a few steps reach ``tol``.
    """
    q = np.asarray(q, dtype=np.float64)
    p = q
    for n in range(1, max_iter + 1):
        d = disp_px(p)
        res = p + d - q
        worst = float(np.sqrt(np.max(np.sum(res * res, axis=-1)))) if res.size else 0.0
        if worst < tol:
            return p, worst, n
        p = q - d
    raise ValueError(
        f"the gel's inverse map did not converge in {max_iter} steps (residual {worst:.2e} px): "
        "the displacement field is not a contraction (too much strain)"
    )


def _dot_pixels(app: GelAppearance, width: int, height: int, disp_px: DisplacementPx) -> np.ndarray:
    """Flat indices of the output pixels that a (displaced) marker can cover.

    The rest dot of centre ``c`` lies in the disc of radius ``R + e/2``; its image under
    ``F(p) = p + d(p)`` is bounded by the image of that circle. With ``d`` Lipschitz
    ``L <= MAX_STRAIN``, the mapped circle stays within ``(1 + L) * arc / 2`` of the
    mapped samples, so the samples' box grown by that slack holds the whole warped dot.
    Every other pixel's exact rest point lies outside all dots: darkness 0.
    """
    outer = app.dot_radius_px + 0.5 * app.dot_edge_px
    angles = np.linspace(0.0, 2.0 * np.pi, _CIRCLE_SAMPLES, endpoint=False)
    ring = outer * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    slack = (1.0 + MAX_STRAIN) * 0.5 * outer * 2.0 * np.pi / _CIRCLE_SAMPLES + 1e-6
    # Markers just outside the image can be pushed in; widen the band until it covers
    # the largest displacement seen (the fields here vary slowly across the border).
    margin = app.spacing_px + outer
    for _ in range(8):
        centres = _lattice_nodes(app, -margin, -margin, width - 1 + margin, height - 1 + margin)
        pts = centres[:, None, :] + ring[None, :, :]
        moved = pts + disp_px(pts)
        reach = float(np.max(np.linalg.norm(moved - centres[:, None, :], axis=-1))) if len(centres) else 0.0
        if reach + slack + 1.0 <= margin:
            break
        margin = reach + slack + app.spacing_px
    lo = np.ceil(moved.min(axis=1) - slack).astype(np.int64)
    hi = np.floor(moved.max(axis=1) + slack).astype(np.int64) + 1
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width, height])
    mask = np.zeros((height, width), dtype=bool)
    for (u0, v0), (u1, v1) in zip(lo, hi, strict=True):
        if u1 > u0 and v1 > v0:
            mask[v0:v1, u0:u1] = True
    return np.flatnonzero(mask)


def _no_displacement(p: np.ndarray) -> np.ndarray:
    return np.zeros_like(p)


def render_gel(
    app: GelAppearance,
    width: int,
    height: int,
    disp_px: DisplacementPx | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """The gel ``(H, W, 3)`` uint8 BGR, warped by ``disp_px`` (a field on REST pixels).

    ``disp_px`` must be a contraction (Lipschitz ``<= MAX_STRAIN``, as every
    :class:`~.contact.ContactLoad` field is). ``None`` renders the rest gel; ``rng=None``
    renders without noise. The inverse map is solved exactly (residual < 1e-4 px) on every
    pixel a marker can reach; the rest are plain gel whatever their exact rest point.
    """
    field = _no_displacement if disp_px is None else disp_px
    idx = _dot_pixels(app, width, height, field)
    q = _pixel_grid(width, height).reshape(-1, 2)[idx]
    p = q if disp_px is None else inverse_map_px(field, q)[0]
    shade = np.ones(width * height, dtype=np.float32)
    shade[idx] -= np.float32(app.dot_darkness) * marker_darkness(app, p).astype(np.float32)
    img = _illumination(app, width, height) * shade.reshape(height, width, 1)
    if rng is not None and app.noise_sigma > 0.0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(app.noise_sigma)
    return np.clip(img + 0.5, 0.0, 255.0).astype(np.uint8)

"""A small rasteriser for the synthetic cameras: a textured table and flat-shaded solids.

Solids are convex polygon meshes drawn back to front (painter's algorithm) after
projection through the calibrated camera model, distortion included; the table is
ray-cast per pixel through the undistorted pixel rays. It is meant to show where the
fingers, objects and containers are, not to be photo-real.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tapvla_convert.geometry.camera import MIN_DEPTH_M, CameraModel
from tapvla_convert.geometry.transforms import invert_transform

#: Table texture: metres covered by the texture and its resolution.
TABLE_X = (-0.4, 1.2)
TABLE_Y = (-0.9, 0.9)
TEXTURE_M_PER_PX = 0.001
LIGHT_DIR = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
_SHIFT = 4  # sub-pixel bits for cv2 polygon filling


@dataclass(frozen=True)
class Mesh:
    """Vertices ``(V, 3)`` in world metres, faces as vertex index tuples (convex, outward CCW), one RGB colour each."""

    vertices: np.ndarray
    faces: tuple[tuple[int, ...], ...]
    colours: tuple[tuple[int, int, int], ...]


def box_mesh(lo: np.ndarray, hi: np.ndarray, T: np.ndarray, colour: tuple[int, int, int]) -> Mesh:
    """An axis-aligned box ``[lo, hi]`` in a local frame placed by ``T`` (4x4)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    faces = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3))
    return Mesh(_apply(T, corners), faces, (colour,) * 6)


def cylinder_mesh(radius: float, z0: float, z1: float, T: np.ndarray, colour: tuple[int, int, int], segments: int = 20) -> Mesh:
    """A cylinder along the local z axis from ``z0`` to ``z1``, placed by ``T``."""
    ang = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=-1)
    bottom = np.concatenate([ring, np.full((segments, 1), z0)], axis=1)
    top = np.concatenate([ring, np.full((segments, 1), z1)], axis=1)
    verts = np.concatenate([bottom, top])
    sides = tuple((i, (i + 1) % segments, segments + (i + 1) % segments, segments + i) for i in range(segments))
    caps = (tuple(range(segments - 1, -1, -1)), tuple(range(segments, 2 * segments)))
    return Mesh(_apply(T, verts), sides + caps, (colour,) * (segments + 2))


def segment_cylinder(p0: np.ndarray, p1: np.ndarray, radius: float, colour: tuple[int, int, int], segments: int = 12) -> Mesh:
    """A cylinder between two world points (robot links drawn as capsules without caps' rounding)."""
    axis = np.asarray(p1, float) - np.asarray(p0, float)
    length = float(np.linalg.norm(axis))
    z = axis / max(length, 1e-9)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = p0
    return cylinder_mesh(radius, 0.0, length, T, colour, segments)


def quad_mesh(half_x: float, half_y: float, z: float, T: np.ndarray, colour: tuple[int, int, int]) -> Mesh:
    """A rectangle in the local xy plane at height ``z``, facing local +z."""
    corners = np.array([[-half_x, -half_y, z], [half_x, -half_y, z], [half_x, half_y, z], [-half_x, half_y, z]])
    return Mesh(_apply(T, corners), ((0, 1, 2, 3),), (colour,))


def _apply(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def table_texture(seed: int) -> np.ndarray:
    """RGB texture of a light wooden table with a 10 cm grid, deterministic for ``seed``."""
    rng = np.random.default_rng(seed)
    w = int(round((TABLE_X[1] - TABLE_X[0]) / TEXTURE_M_PER_PX))
    h = int(round((TABLE_Y[1] - TABLE_Y[0]) / TEXTURE_M_PER_PX))
    grain = cv2.resize(rng.normal(0.0, 1.0, (h // 8, w // 64)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.normal(0.0, 1.0, (h, w)).astype(np.float32), (0, 0), 1.5)
    base = np.array([196.0, 170.0, 132.0], dtype=np.float32)  # RGB
    tex = base[None, None, :] * (1.0 + 0.06 * grain[..., None] + 0.03 * fine[..., None])
    xs = TABLE_X[0] + (np.arange(w) + 0.5) * TEXTURE_M_PER_PX
    ys = TABLE_Y[0] + (np.arange(h) + 0.5) * TEXTURE_M_PER_PX
    on_x = np.abs(((xs + 0.05) % 0.1) - 0.05) < 0.0015
    on_y = np.abs(((ys + 0.05) % 0.1) - 0.05) < 0.0015
    grid = on_y[:, None] | on_x[None, :]
    tex[grid] *= 0.72
    return np.clip(tex, 0, 255).astype(np.uint8)


class CameraRenderer:
    """Renders the scene as one calibrated camera sees it."""

    def __init__(self, camera: CameraModel, texture: np.ndarray) -> None:
        self.camera = camera
        self.texture = texture
        self._rays = camera.pixel_rays().reshape(-1, 3)  # fixed in the camera frame
        # Beyond the image corners a distortion polynomial is meaningless (it can fold back):
        # vertices out there are projected with the distortion held at its value at this radius.
        self._r2_limit = 1.2 * float(np.max(self._rays[:, 0] ** 2 + self._rays[:, 1] ** 2))
        self._background_cache: tuple[bytes, np.ndarray] | None = None

    def _background(self, T_world_cam: np.ndarray) -> np.ndarray:
        key = T_world_cam.tobytes()
        if self._background_cache is not None and self._background_cache[0] == key:
            return self._background_cache[1].copy()
        cam = self.camera
        dirs = self._rays @ T_world_cam[:3, :3].T
        origin = T_world_cam[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -origin[2] / dirs[:, 2]
        hit = s > 0
        x = origin[0] + s * dirs[:, 0]
        y = origin[1] + s * dirs[:, 1]
        map_x = ((x - TABLE_X[0]) / TEXTURE_M_PER_PX - 0.5).astype(np.float32)
        map_y = ((y - TABLE_Y[0]) / TEXTURE_M_PER_PX - 0.5).astype(np.float32)
        map_x[~hit] = -10.0
        map_y[~hit] = -10.0
        shape = (cam.height, cam.width)
        img = cv2.remap(self.texture, map_x.reshape(shape), map_y.reshape(shape), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=(92, 96, 104))
        # Distance haze makes the far floor darker, so depth reads in the image.
        dist = np.where(hit, s, 4.0).reshape(shape)
        img = (img.astype(np.float32) * np.clip(1.15 - 0.18 * dist, 0.55, 1.0)[..., None]).astype(np.uint8)
        self._background_cache = (key, img)
        return img.copy()

    def _project_for_drawing(self, pc: np.ndarray) -> np.ndarray:
        """Distorted projection, with the distortion frozen outside the calibrated field of view."""
        z = np.maximum(pc[:, 2], MIN_DEPTH_M)
        x, y = pc[:, 0] / z, pc[:, 1] / z
        r2 = x * x + y * y
        scale = np.ones_like(r2)
        far = r2 > self._r2_limit
        if np.any(far):
            s = np.sqrt(self._r2_limit / r2[far])
            scale[far] = s
        inside = np.stack([x * scale, y * scale, np.ones_like(x)], axis=-1)
        uv_in, _ = self.camera.project(inside)
        centre = self.camera.K[:2, 2]
        return centre + (uv_in - centre) / scale[:, None]

    def render(self, T_world_cam: np.ndarray, meshes: list[Mesh], gain: float = 1.0, tint: np.ndarray | None = None) -> np.ndarray:
        """RGB image ``(H, W, 3)`` uint8 of the table and ``meshes`` under a global light gain and colour tint."""
        img = self._background(T_world_cam)
        T_cam_world = invert_transform(T_world_cam)
        cam_pos = T_world_cam[:3, 3]
        polys: list[tuple[float, np.ndarray, tuple[int, int, int]]] = []
        for mesh in meshes:
            pc = mesh.vertices @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
            uv = self._project_for_drawing(pc)
            for face, colour in zip(mesh.faces, mesh.colours):
                idx = list(face)
                if np.any(pc[idx, 2] <= MIN_DEPTH_M * 20):
                    continue  # near-plane clipping: drop faces that reach behind the lens
                wv = mesh.vertices[idx]
                e1, e2 = wv[1] - wv[0], wv[2] - wv[0]
                normal = np.array([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]])
                norm = float(np.sqrt(normal @ normal))
                if norm < 1e-12 or float(normal @ (cam_pos - wv[0])) <= 0:
                    continue  # back face
                shade = 0.45 + 0.55 * max(0.0, float(normal @ LIGHT_DIR) / norm)
                col = tuple(int(min(255, c * shade)) for c in colour)
                polys.append((float(pc[idx, 2].mean()), uv[idx], col))
        for _, uv, col in sorted(polys, key=lambda p: -p[0]):
            if not np.all(np.abs(uv) < 1e5):
                continue
            pts = np.round(uv * (1 << _SHIFT)).astype(np.int32)
            cv2.fillConvexPoly(img, pts, col, lineType=cv2.LINE_AA, shift=_SHIFT)
        out = img.astype(np.float32) * gain
        if tint is not None:
            out *= tint[None, None, :]
        return np.clip(out, 0, 255).astype(np.uint8)

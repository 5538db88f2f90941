"""The rig's geometry in one place: kinematics, camera mounts and tactile sensor frames.

Pure geometry, built from a validated rig config by :func:`tapvla_convert.rig.rig_geometry`. Camera poses are world poses of optical frames:
fixed cameras have a constant ``T_world_cam``; a camera attached to a link (the wrist
camera) is ``FK(link) @ T_link_cam``. Sensor poses are ``FK(finger link) @ T_link_sensor``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tapvla_convert.geometry.camera import CameraModel
from tapvla_convert.geometry.sensor import SensorPlane, cell_centres_px

if TYPE_CHECKING:
    from tapvla_convert.geometry.kinematics import RobotKinematics


@dataclass(frozen=True)
class MountedCamera:
    """A calibrated camera and where it is: ``T_parent_cam`` on ``parent`` (the base frame or a link)."""

    name: str
    model: CameraModel
    parent: str
    T_parent_cam: np.ndarray


@dataclass(frozen=True)
class TactileSensor:
    """A gel on a finger link: its frame, its image plane and the pooling grid."""

    name: str
    link: str
    T_link_sensor: np.ndarray
    plane: SensorPlane
    rows: int
    cols: int

    @functools.cached_property
    def _grid(self) -> np.ndarray:
        centres = cell_centres_px(self.plane.width_px, self.plane.height_px, self.rows, self.cols)
        xy = self.plane.pixel_to_sensor(centres)
        grid = np.concatenate([xy, np.zeros(xy.shape[:-1] + (1,))], axis=-1)
        grid.setflags(write=False)
        return grid

    def grid_points(self) -> np.ndarray:
        """Start points ``(rows, cols, 3)`` of the drawn vectors in the sensor frame: cell centres on the gel (z = 0)."""
        return self._grid


class RigGeometry:
    """Poses of every camera and tactile sensor for batches of joint states and gripper widths."""

    def __init__(self, kinematics: RobotKinematics, base_frame: str, cameras: list[MountedCamera], sensors: list[TactileSensor]) -> None:
        self.kinematics = kinematics
        self.base_frame = base_frame
        self.cameras = {c.name: c for c in cameras}
        self.sensors = {s.name: s for s in sensors}

    def links_needed(self, extra: tuple[str, ...] = ()) -> list[str]:
        links = {c.parent for c in self.cameras.values() if c.parent != self.base_frame}
        links |= {s.link for s in self.sensors.values()}
        return sorted(links | set(extra))

    def poses(self, q: np.ndarray, width: np.ndarray | None, extra_links: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
        """``T_world_x`` ``(N, 4, 4)`` for every camera, sensor and requested link, keyed by name.

        Cameras and sensors are keyed ``camera:<name>`` and ``sensor:<name>``.
        """
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        n = q.shape[0]
        fk = self.kinematics.fk(q, width, links=self.links_needed(extra_links))
        out: dict[str, np.ndarray] = {link: fk[link] for link in extra_links}
        for cam in self.cameras.values():
            if cam.parent == self.base_frame:
                out[f"camera:{cam.name}"] = np.broadcast_to(cam.T_parent_cam, (n, 4, 4)).copy()
            else:
                out[f"camera:{cam.name}"] = fk[cam.parent] @ cam.T_parent_cam
        for s in self.sensors.values():
            out[f"sensor:{s.name}"] = fk[s.link] @ s.T_link_sensor
        return out


def project_sensor_points(camera: MountedCamera, T_world_cam: np.ndarray, T_world_sensor: np.ndarray,
                          points_sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``(N, P, 2)`` and in-front mask of sensor-frame points ``(P, 3)`` or ``(N, P, 3)`` over N frames."""
    pts = np.asarray(points_sensor, dtype=np.float64)
    if pts.ndim == 2:
        pts = np.broadcast_to(pts, (T_world_sensor.shape[0],) + pts.shape)
    world = np.einsum("nij,npj->npi", T_world_sensor[:, :3, :3], pts) + T_world_sensor[:, None, :3, 3]
    return camera.model.project_world(world, T_world_cam[:, None])

"""The configured rig: the geometry (kinematics, camera mounts, gel frames) of a validated rig config.

The one place where the config's words become :mod:`tapvla_convert.geometry`'s objects, so that
geometry stays free of the config and every stage (annotate, the live annotator, synth) builds the
same rig the same way.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from tapvla_convert.config import RigConfig
from tapvla_convert.errors import ConfigError
from tapvla_convert.geometry.calibration_io import Intrinsics
from tapvla_convert.geometry.rig import MountedCamera, RigGeometry, TactileSensor


def rig_geometry(cfg: RigConfig, camera_info: Mapping[str, Intrinsics] | None = None) -> RigGeometry:
    """The geometry of a configured rig. ``camera_info`` supplies the intrinsics of cameras
    whose config reads them from a CameraInfo topic (keyed by camera name)."""
    from tapvla_convert.geometry.kinematics import RobotKinematics  # torch: imported by the stages that run FK, not by export's drawing

    kin = RobotKinematics(cfg.robot.urdf, cfg.robot.arm_joints, base_link=cfg.robot.base_frame,
                          finger_joint=cfg.robot.finger_joint, finger_joint_per_width=cfg.robot.finger_joint_per_width)
    cameras = []
    for cam in cfg.cameras:
        intr = cam.intrinsics or (camera_info or {}).get(cam.name)
        if intr is None:
            raise ConfigError(f"{cfg.source}: camera '{cam.name}' reads its intrinsics from topic "
                              f"{cam.camera_info_topic}, and none were given")
        cameras.append(MountedCamera(cam.name, intr.camera_model(), cam.mount.parent, np.asarray(cam.mount.T_parent_child)))
    sensors = [TactileSensor(t.name, t.link, t.T_link_sensor, t.plane, t.grid_rows, t.grid_cols) for t in cfg.tactile]
    return RigGeometry(kin, cfg.robot.base_frame, cameras, sensors)

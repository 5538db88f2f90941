"""The online face of the annotation: on the robot, live tactile pairs and camera images in,
the annotated images the policy was trained on out.

>>> ann = TactileAnnotator.from_files("rig.yaml", "stats.json", task="medicine")   # doctest: +SKIP
>>> ann.update_tactile(t_ns, {"left": gel_l, "right": gel_r}, grasped)              # each tactile pair
>>> views = ann.annotate({"left_shoulder": img0, "right_shoulder": img1, "wrist": img2}, q, width)

It calls the very functions the offline path calls (``ShearEstimator.step`` as ingest
does, ``view_segments`` as annotate does, ``draw_at_size`` as export does), so for the
same inputs its images are byte-identical to the exported ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from tapvla_convert.annotate.drawing import Scale, colormap_lut, draw_at_size, lift_all, task_scale, view_segments
from tapvla_convert.config import RigConfig, load_rig
from tapvla_convert.errors import ConfigError
from tapvla_convert.geometry.calibration_io import Intrinsics
from tapvla_convert.geometry.rig import RigGeometry
from tapvla_convert.rig import rig_geometry
from tapvla_convert.stats import Stats, load_stats
from tapvla_convert.tactile import ShearEstimator


class TactileAnnotator:
    """Stateful per robot episode: holds each finger's base image; :meth:`reset` between episodes."""

    def __init__(self, rig: RigConfig, stats: Stats, task: str, camera_info: Mapping[str, Intrinsics] | None = None,
                 arrows: bool = False, channel_order: str = "rgb", output_size: tuple[int, int] | None = None) -> None:
        """``output_size`` (w, h): resize the views and draw there, as ``tapvla export --resize HxW`` does."""
        self.rig = rig
        self.scale: Scale = task_scale(stats, task)
        self.lut = colormap_lut(stats.colormap)
        self.geometry: RigGeometry = rig_geometry(rig, camera_info)
        self.arrows = arrows
        self.output_size = output_size
        self.estimators = {t.name: ShearEstimator.from_config(t, rig.gripper, channel_order) for t in rig.tactile}
        self.pooled = {t.name: np.zeros((t.grid_rows, t.grid_cols, 2), np.float32) for t in rig.tactile}

    @classmethod
    def from_files(cls, rig_path: str | Path, stats_path: str | Path, task: str, **kwargs: object) -> TactileAnnotator:
        return cls(load_rig(Path(rig_path)), load_stats(Path(stats_path)), task, **kwargs)  # type: ignore[arg-type]

    def reset(self) -> None:
        """A new episode: the next tactile pair becomes the base images."""
        for est in self.estimators.values():
            est.reset()
        for p in self.pooled.values():
            p[...] = 0.0

    def update_tactile(self, t_ns: int, images: Mapping[str, np.ndarray], grasped: bool) -> dict[str, np.ndarray]:
        """Feed one image per tactile sensor with the current grasp state; returns the pooled shear."""
        missing = [name for name in self.estimators if name not in images]
        if missing:
            raise ConfigError(f"update_tactile needs an image of every tactile sensor; missing {', '.join(missing)}")
        for name, est in self.estimators.items():
            self.pooled[name] = est.step(int(t_ns), images[name], bool(grasped)).pooled
        return dict(self.pooled)

    def annotate(self, images: Mapping[str, np.ndarray], q: np.ndarray, gripper_width: float | None,
                 joints_per_camera: Mapping[str, tuple[np.ndarray, float | None]] | None = None) -> dict[str, np.ndarray]:
        """The camera images (RGB, any subset of the rig's cameras) with the current shear drawn.

        ``q`` and ``gripper_width`` are the robot's state when the images were taken;
        ``joints_per_camera`` can give each camera its own state (cameras not in sync)."""
        out = {}
        sensors = list(self.geometry.sensors.values())
        lifted = lift_all(sensors, {name: p[None] for name, p in self.pooled.items()}, self.scale)
        shared = None
        for name, img in images.items():
            if name not in self.geometry.cameras:
                raise ConfigError(f"camera {name!r} is not in the rig config (cameras: {', '.join(self.geometry.cameras)})")
            if joints_per_camera and name in joints_per_camera:
                qc, wc = joints_per_camera[name]
                poses = self._poses(qc, wc)
            else:
                shared = shared or self._poses(q, gripper_width)  # one FK for every camera that shares the state
                poses = shared
            (segs,) = view_segments(self.geometry.cameras[name], sensors, poses[f"camera:{name}"],
                                    {s.name: poses[f"sensor:{s.name}"] for s in sensors}, lifted)
            out[name] = draw_at_size(img, segs, self.lut, self.output_size, self.arrows)
        return out

    def _poses(self, q: np.ndarray, width: float | None) -> dict[str, np.ndarray]:
        w = None if width is None else np.array([width], dtype=np.float64)
        return self.geometry.poses(np.asarray(q, dtype=np.float64)[None], w)

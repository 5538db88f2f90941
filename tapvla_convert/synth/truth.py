"""Ground truth written beside each synthetic recording, and its reader.

``<recording>.truth.npz`` holds named arrays (stamps in int64 ns) and a JSON ``meta``
entry. It is written with fixed zip timestamps so that a seed gives byte-identical
files. Keys:

* ``joint/t_ns``, ``joint/q``, ``joint/width``: the true arm joints and gripper width at
  every joint-state stamp; ``joint/T_world_<sensor>``: the fingertip (gel) poses there.
* ``command/change_ns``: the true times the gripper command changed.
* ``tactile/<sensor>/t_ns``, ``.../loads`` (``(T, 7)``: centre x, y, radius, shear x, y,
  twist, squeeze; NaN rows where the gel is untouched), ``.../pooled_px`` (``(T, rows,
  cols, 2)`` displacement from the rest gel, image pixels), ``.../T_world_sensor``.
* ``camera/<camera>/t_ns``, ``.../T_world_cam``, ``.../grid_px/<sensor>`` (``(T, rows,
  cols, 2)``: the pixel of every sensor grid point, NaN behind the camera) and
  ``.../grid_visible/<sensor>``.

The dense displacement of a tactile frame is exact from its load parameters:
:meth:`GroundTruth.dense_displacement_px`.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from tapvla_convert.errors import RecordingError
from tapvla_convert.geometry.sensor import SensorPlane
from tapvla_convert.synth.contact import ContactLoad, dense_displacement_px

SUFFIX = ".truth.npz"
_EPOCH = (1980, 1, 1, 0, 0, 0)


def truth_path(recording: Path) -> Path:
    """Where the ground truth of ``recording`` lives."""
    return recording.with_name(recording.name + SUFFIX)


def loads_to_rows(loads: list[tuple[ContactLoad, ...]]) -> np.ndarray:
    """One row of load parameters per frame (a single patch per gel), NaN where untouched."""
    rows = np.full((len(loads), 7), np.nan)
    for i, frame in enumerate(loads):
        if frame:
            (ld,) = frame
            rows[i] = (*ld.centre_m, ld.radius_m, *ld.shear_m, ld.twist_rad, ld.squeeze)
    return rows


def rows_to_loads(row: np.ndarray) -> tuple[ContactLoad, ...]:
    if np.isnan(row[0]):
        return ()
    cx, cy, r, sx, sy, tw, sq = (float(v) for v in row)
    return (ContactLoad(centre_m=(cx, cy), radius_m=r, shear_m=(sx, sy), twist_rad=tw, squeeze=sq),)


def save_truth(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write the arrays and meta atomically, with fixed zip timestamps (deterministic bytes)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for key in sorted(arrays):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(arrays[key]), allow_pickle=False)
                zf.writestr(zipfile.ZipInfo(key + ".npy", date_time=_EPOCH), buf.getvalue(), zipfile.ZIP_DEFLATED)
            zf.writestr(zipfile.ZipInfo("meta.json", date_time=_EPOCH), json.dumps(meta, sort_keys=True, indent=1))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class GroundTruth:
    """Read access to one recording's ground truth."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(f"no ground truth at {self.path}; it is written by `tapvla synth` beside each recording")
        with zipfile.ZipFile(self.path) as zf:
            self.meta: dict[str, Any] = json.loads(zf.read("meta.json"))
            self._arrays = {
                name[: -len(".npy")]: np.lib.format.read_array(io.BytesIO(zf.read(name)), allow_pickle=False)
                for name in zf.namelist()
                if name.endswith(".npy")
            }

    @classmethod
    def for_recording(cls, recording: Path) -> GroundTruth:
        return cls(truth_path(Path(recording)))

    def __getitem__(self, key: str) -> np.ndarray:
        return self._arrays[key]

    def keys(self) -> list[str]:
        return sorted(self._arrays)

    def plane(self, sensor: str) -> SensorPlane:
        p = self.meta["sensors"][sensor]
        return SensorPlane(p["width_px"], p["height_px"], p["m_per_px"], p["u_axis"], p["v_axis"])

    def dense_displacement_px(self, sensor: str, index: int) -> np.ndarray:
        """Exact displacement ``(H, W, 2)`` from the rest gel at tactile frame ``index``."""
        loads = rows_to_loads(self[f"tactile/{sensor}/loads"][index])
        plane = self.plane(sensor)
        if not loads:
            return np.zeros((plane.height_px, plane.width_px, 2))
        return dense_displacement_px(loads, plane)

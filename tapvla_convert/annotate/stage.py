"""The annotate stage: per episode and camera, the shear segments of every frame, stored in the
workspace (export burns them into the frames with a single lossy encode), and previews.

``episodes/<id>/annotation/<camera>.parquet``: one row per frame, ``frame_index`` and the
segments' ends ``x0, y0, x1, y1`` (pixels, float64 lists), colour value ``value`` in
[0, 1] and ``cell`` (sensor index * rows * cols + row-major cell index). The poses are those at each camera image's stamp (``camera_joint_positions.*``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tapvla_convert import __version__
from tapvla_convert.annotate.drawing import FrameSegments, Scale, colormap_lut, draw_segments, lift_all, task_scale, view_segments
from tapvla_convert.config import RigConfig, load_rig
from tapvla_convert.errors import WorkspaceError
from tapvla_convert.geometry.calibration_io import Intrinsics
from tapvla_convert.geometry.rig import RigGeometry
from tapvla_convert.rig import rig_geometry
from tapvla_convert.stats import load_stats
from tapvla_convert.workspace import (Workspace, atomic_write_bytes, disk_full_message, file_digest, is_disk_full, safe_name,
                        sha256_json, write_parquet)

STAGE = "annotate"
SEGMENT_SCHEMA = pa.schema([("frame_index", pa.int64()), ("x0", pa.list_(pa.float64())), ("y0", pa.list_(pa.float64())),
                            ("x1", pa.list_(pa.float64())), ("y1", pa.list_(pa.float64())), ("value", pa.list_(pa.float64())),
                            ("cell", pa.list_(pa.int32()))])


def geometry_for(cfg: RigConfig, ingest_manifest: dict[str, Any]) -> RigGeometry:
    """The rig geometry of one recording: intrinsics as ingest recorded them (file or CameraInfo)."""
    cams = ingest_manifest["cameras"]
    info = {name: Intrinsics(c["width"], c["height"], np.asarray(c["K"]), np.asarray(c["D"]), c["model"]) for name, c in cams.items()}
    return rig_geometry(cfg, info)


def segments_table(frame_index: np.ndarray, segs: list[FrameSegments]) -> pa.Table:
    cols = [pa.array(frame_index, pa.int64())]
    for get in (lambda s: s.start[:, 0], lambda s: s.start[:, 1], lambda s: s.end[:, 0], lambda s: s.end[:, 1], lambda s: s.value):
        cols.append(pa.array([get(s).tolist() for s in segs], pa.list_(pa.float64())))
    cols.append(pa.array([s.cell.tolist() if s.cell is not None else [] for s in segs], pa.list_(pa.int32())))
    return pa.table(cols, schema=SEGMENT_SCHEMA)


def read_segments(ws: Workspace, episode_id: str, camera: str) -> dict[int, FrameSegments]:
    """The stored segments of one camera, by frame index."""
    path = ws.episode_dir(episode_id) / "annotation" / f"{safe_name(camera)}.parquet"
    if not path.is_file():
        raise WorkspaceError(f"episode {episode_id} has no annotation for camera {camera}; run `tapvla annotate -w {ws.root}`")
    t = pq.read_table(path).to_pydict()
    out = {}
    for i, fi in enumerate(t["frame_index"]):
        out[fi] = FrameSegments(np.stack([t["x0"][i], t["y0"][i]], -1).reshape(-1, 2),
                                np.stack([t["x1"][i], t["y1"][i]], -1).reshape(-1, 2), np.asarray(t["value"][i], dtype=np.float64),
                                np.asarray(t["cell"][i], dtype=np.int64))
    return out


def frame_inputs(cfg: RigConfig, frames: pa.Table, camera: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Joint positions and gripper width at each frame's image of ``camera``."""
    q = np.asarray(frames.column(f"camera_joint_positions.{camera}").to_pylist(), dtype=np.float64)
    wcol = f"camera_gripper_width.{camera}"
    width = np.asarray(frames.column(wcol).to_pylist(), dtype=np.float64) if wcol in frames.column_names else None
    return q, width


def pooled_of(cfg: RigConfig, frames: pa.Table) -> dict[str, np.ndarray]:
    out = {}
    for t in cfg.tactile:
        flat = np.asarray(frames.column(f"shear.{t.name}").to_pylist(), dtype=np.float32)
        out[t.name] = flat.reshape(-1, t.grid_rows, t.grid_cols, 2)
    return out


def episode_segments(cfg: RigConfig, geometry: RigGeometry, frames: pa.Table, scale: Scale) -> dict[str, list[FrameSegments]]:
    """Every camera's segments for every frame of an episode (batched FK and projection)."""
    sensors = [geometry.sensors[t.name] for t in cfg.tactile]
    lifted = lift_all(sensors, pooled_of(cfg, frames), scale)
    valid = {t.name: np.asarray(frames.column(f"tactile_valid.{t.name}").to_pylist(), dtype=bool)
             for t in cfg.tactile if f"tactile_valid.{t.name}" in frames.column_names}
    out = {}
    for cam in cfg.cameras:
        q, width = frame_inputs(cfg, frames, cam.name)
        poses = geometry.poses(q, width)
        mounted = geometry.cameras[cam.name]
        out[cam.name] = view_segments(mounted, sensors, poses[f"camera:{cam.name}"],
                                      {s.name: poses[f"sensor:{s.name}"] for s in sensors}, lifted, valid)
    return out


@dataclass
class AnnotateResult:
    episode: str
    status: str  # done | skipped | failed
    frames: int = 0
    segments: int = 0
    error: str | None = None


def annotate_job(ws_root: Path, episode_id: str, force: bool, preview: bool, mp4: bool, arrows: bool) -> AnnotateResult:
    """One episode: segments of every camera, then the preview (the unit an executor runs)."""
    ws = Workspace.open(ws_root)
    cfg = load_rig(ws.rig_path())
    try:
        stats = load_stats(ws.root / "stats.json")
        manifest = _ingest_manifest_of(ws, episode_id)
        frames = ws.frames(episode_id)
        task = frames.column("task")[0].as_py()
        scale = task_scale(stats, task)
        key = {"inputs": sha256_json(manifest["files"]), "stats": file_digest(ws.root / "stats.json"),
               "tool": __version__, "rig": cfg.digest(), "preview": [preview, mp4, arrows]}
        if not force and ws.manifest_complete(ws.read_manifest(STAGE, episode_id), key):
            return AnnotateResult(episode_id, "skipped", frames.num_rows)
        geometry = geometry_for(cfg, manifest)
        segs = episode_segments(cfg, geometry, frames, scale)
        files = []
        fi = np.asarray(frames.column("frame_index").to_pylist(), dtype=np.int64)
        for cam, per_frame in segs.items():
            path = ws.episode_dir(episode_id) / "annotation" / f"{safe_name(cam)}.parquet"
            write_parquet(path, segments_table(fi, per_frame))
            files.append(path)
        if preview:
            lut = colormap_lut(stats.colormap)
            files.append(write_preview_sheet(ws, cfg, episode_id, frames, segs, lut, arrows))
            if mp4:
                files.append(write_preview_mp4(ws, cfg, episode_id, segs, lut, arrows))
        n = sum(len(s.value) for per in segs.values() for s in per)
        ws.write_manifest(STAGE, episode_id, key, files, {"episode": episode_id, "task": task, "frames": frames.num_rows,
                                                          "segments": n})
        return AnnotateResult(episode_id, "done", frames.num_rows, n)
    except WorkspaceError as exc:
        return AnnotateResult(episode_id, "failed", error=str(exc))
    except OSError as exc:  # the disk (full, or gone): the episode has no manifest, so a rerun redoes it
        msg = disk_full_message(exc, ws.root, "tapvla annotate") if is_disk_full(exc) else f"writing into {ws.root}: {exc}"
        return AnnotateResult(episode_id, "failed", error=msg)


def _ingest_manifest_of(ws: Workspace, episode_id: str) -> dict[str, Any]:
    for m in ws.manifests("ingest"):
        if any(e["id"] == episode_id for e in m.get("episodes", [])):
            return m
    raise WorkspaceError(f"episode {episode_id} is not in any ingest manifest of {ws.root}")


# --------------------------------------------------------------------------- previews

def _moments(n: int, count: int = 6) -> list[int]:
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, count)})


def _tactile_with_field(img: np.ndarray, pooled: np.ndarray, gain: float = 4.0) -> np.ndarray:
    """A gel image with its pooled field drawn as arrows (x ``gain`` so small shears show)."""
    out = np.ascontiguousarray(img).copy()
    h, w = out.shape[:2]
    rows, cols = pooled.shape[:2]
    for r in range(rows):
        for c in range(cols):
            u0, v0 = (c + 0.5) * w / cols, (r + 0.5) * h / rows
            du, dv = pooled[r, c] * gain
            cv2.arrowedLine(out, (int(u0 * 16), int(v0 * 16)), (int((u0 + du) * 16), int((v0 + dv) * 16)),
                            (255, 40, 40), 1, cv2.LINE_AA, 4, 0.3)
    return out


def _zoom(img: np.ndarray, segs: FrameSegments, height: int) -> np.ndarray:
    """A square crop around the drawn vectors, enlarged (nearest neighbour, so pixels stay honest)."""
    h, w = img.shape[:2]
    if len(segs.start) == 0:
        return np.zeros((height, height, 3), np.uint8)
    pts = np.concatenate([segs.start, segs.end])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    side = int(max(32, 1.6 * (hi - lo).max()))
    cx, cy = (lo + hi) / 2
    x0 = int(np.clip(cx - side / 2, 0, max(0, w - side)))
    y0 = int(np.clip(cy - side / 2, 0, max(0, h - side)))
    crop = img[y0:y0 + side, x0:x0 + side]
    return cv2.resize(crop, (height, height), interpolation=cv2.INTER_NEAREST)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (min(out.shape[1], 8 * len(text) + 8), 18), (0, 0, 0), -1)
    cv2.putText(out, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _fit(img: np.ndarray, height: int) -> np.ndarray:
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return cv2.resize(img, (int(round(img.shape[1] * height / img.shape[0])), height), interpolation=cv2.INTER_AREA)


def write_preview_sheet(ws: Workspace, cfg: RigConfig, episode_id: str, frames: pa.Table,
                        segs: dict[str, list[FrameSegments]], lut: np.ndarray, arrows: bool, height: int = 200) -> Path:
    """``previews/<episode>.png``: rows = moments; every annotated view and a zoom on its vectors, then both
    gels with their pooled fields."""
    n = frames.num_rows
    moments = _moments(n)
    wanted = set(moments)
    views = {c.name: dict(ws.iter_images(episode_id, "cameras", c.name, wanted)) for c in cfg.cameras}
    gels = {t.name: dict(ws.iter_images(episode_id, "tactile", t.name, wanted)) for t in cfg.tactile}
    pooled = pooled_of(cfg, frames)
    t_s = frames.column("time_s").to_pylist()
    rows = []
    for k in moments:
        tiles = []
        for c in cfg.cameras:
            drawn = draw_segments(views[c.name][k], segs[c.name][k], lut, arrows=arrows)
            tiles.append(_label(_fit(drawn, height), f"{c.name}  t={t_s[k]:.1f}s"))
            tiles.append(_label(_zoom(drawn, segs[c.name][k], height), f"{c.name} zoom"))
        tiles += [_label(_fit(_tactile_with_field(gels[t.name][k], pooled[t.name][k]), height), f"gel {t.name} (x4)")
                  for t in cfg.tactile]
        rows.append(np.concatenate(tiles, axis=1))
    sheet = np.concatenate(rows, axis=0)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    path = ws.root / "previews" / f"{safe_name(episode_id)}.png"
    atomic_write_bytes(path, buf.tobytes())
    return path


def write_preview_mp4(ws: Workspace, cfg: RigConfig, episode_id: str, segs: dict[str, list[FrameSegments]],
                      lut: np.ndarray, arrows: bool, height: int = 240) -> Path:
    """``previews/<episode>.mp4``: the annotated views side by side, H.264, at the dataset's fps."""
    import av

    path = ws.root / "previews" / f"{safe_name(episode_id)}.mp4"
    tmp = path.with_name(f".tmp-{path.name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    streams = [ws.iter_images(episode_id, "cameras", c.name) for c in cfg.cameras]
    container = av.open(str(tmp), "w")
    try:
        stream = None
        for frame_views in zip(*streams):
            k = frame_views[0][0]
            row = np.concatenate([_fit(draw_segments(img, segs[c.name][k], lut, arrows=arrows), height)
                                  for c, (_, img) in zip(cfg.cameras, frame_views)], axis=1)
            row = row[: row.shape[0] // 2 * 2, : row.shape[1] // 2 * 2]
            if stream is None:
                stream = container.add_stream("libx264", rate=cfg.fps)
                stream.width, stream.height, stream.pix_fmt = row.shape[1], row.shape[0], "yuv420p"
                stream.options = {"crf": "23"}
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(row), format="rgb24")):
                container.mux(packet)
        if stream is not None:
            for packet in stream.encode():
                container.mux(packet)
        container.close()
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


__all__ = ["annotate_job", "episode_segments", "geometry_for", "read_segments", "segments_table"]

"""What the LeRobot writers (v3.0 in ``lerobot_v3``, v2.1 in ``lerobot_v21``) share.

Both formats carry the same data columns (the state, the action, then LeRobot's five
bookkeeping columns), the same ``info.json`` features, the same per-episode stats and the same
video encoding; they differ in how episodes are laid out in files and in how the metadata is
stored. This module holds the shared part: reading one episode's numbers from the workspace,
its data columns and table, its stats, streaming its images through video encoders, and the
feature descriptions. See ``docs/lerobot_formats.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pyarrow as pa

from tapvla_convert.config import RigConfig
from tapvla_convert.errors import ExportError
from tapvla_convert.workspace import Workspace, atomic_write_bytes
from tapvla_convert.export import stats as fstats
from tapvla_convert.export.frames import View, episode_images
from tapvla_convert.export.video import VideoSettings, VideoWriter

DEFAULT_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
INT_COLUMNS = DEFAULT_COLUMNS[1:]

# How the Hugging Face `datasets` library names a fixed-length list in the parquet schema
# metadata it reads its feature types from: `datasets` 4 (lerobot 0.4) writes "List", `datasets`
# 3 (lerobot 0.3) only knows "Sequence" and refuses a file that says "List".
HF_LIST_V4 = "List"
HF_LIST_V3 = "Sequence"


def data_schema(n_state: int, n_action: int, hf_list_type: str = HF_LIST_V4) -> pa.Schema:
    """The data parquet schema (fixed-size float32 lists, LeRobot's column order) with the
    ``huggingface`` feature metadata in the dialect of ``hf_list_type``."""
    fields = [("observation.state", pa.list_(pa.float32(), n_state)), ("action", pa.list_(pa.float32(), n_action)),
              ("timestamp", pa.float32()), ("frame_index", pa.int64()), ("episode_index", pa.int64()),
              ("index", pa.int64()), ("task_index", pa.int64())]
    hf = {"observation.state": {"feature": {"dtype": "float32", "_type": "Value"}, "length": n_state, "_type": hf_list_type},
          "action": {"feature": {"dtype": "float32", "_type": "Value"}, "length": n_action, "_type": hf_list_type},
          "timestamp": {"dtype": "float32", "_type": "Value"}}
    hf |= {k: {"dtype": "int64", "_type": "Value"} for k in INT_COLUMNS}
    # The Hugging Face `datasets` library reads its feature types from this metadata.
    meta = {b"huggingface": json.dumps({"info": {"features": hf}}).encode()}
    return pa.schema(fields, metadata=meta)


@dataclass(frozen=True)
class EpisodeData:
    """One episode's numbers from the workspace (small: no images)."""

    state: np.ndarray  # (n, n_state) float32
    action: np.ndarray  # (n, n_action) float32
    task: str

    @property
    def length(self) -> int:
        return int(self.state.shape[0])


def read_episode(ws: Workspace, episode_id: str, n_action: int) -> EpisodeData:
    frames = ws.frames(episode_id, ["frame_index", "joint_positions", "action", "instruction"])
    if frames.num_rows == 0:
        raise ExportError(f"episode {episode_id} has no frames")
    state = np.asarray(frames.column("joint_positions").to_pylist(), dtype=np.float32)
    action = np.asarray(frames.column("action").to_pylist(), dtype=np.float32)
    if action.shape[1] != n_action:
        raise ExportError(f"episode {episode_id} has {action.shape[1]}-dim actions, the dataset {n_action}")
    return EpisodeData(state, action, frames.column("instruction")[0].as_py())


def episode_columns(data: EpisodeData, episode_index: int, first_index: int, task_index: int, fps: int) -> dict[str, np.ndarray]:
    """The data columns of one episode: ``timestamp = frame_index / fps`` (float32), ``index``
    from ``first_index`` on."""
    n = data.length
    idx = np.arange(n, dtype=np.int64)
    return {"observation.state": data.state, "action": data.action, "timestamp": (idx / fps).astype(np.float32),
            "frame_index": idx, "episode_index": np.full(n, episode_index, dtype=np.int64),
            "index": first_index + idx, "task_index": np.full(n, task_index, dtype=np.int64)}


def data_table(schema: pa.Schema, cols: dict[str, np.ndarray]) -> pa.Table:
    arrays = {k: pa.FixedSizeListArray.from_arrays(pa.array(cols[k].ravel()), cols[k].shape[1])
              for k in ("observation.state", "action")}
    arrays |= {k: pa.array(cols[k]) for k in DEFAULT_COLUMNS}
    return pa.table(arrays, schema=schema)


def numeric_stats(cols: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """Per-episode stats of the data columns (vectors per dimension, scalars with shape (1,))."""
    return {k: fstats.vector_stats(v if v.ndim == 2 else v[:, None]) for k, v in cols.items()}


def encode_episode_images(ws: Workspace, episode_id: str, views: list[View], colormap: str, n: int,
                          writer_for: Callable[[View], VideoWriter]) -> dict[str, dict[str, np.ndarray]]:
    """Stream the episode's rendered images, frame by frame, into ``writer_for(view)``; return
    each view's image stats (from LeRobot's sample of frames, of which only histograms are kept:
    memory stays flat in the episode's length)."""
    sample = set(fstats.sample_indices(n))
    sampled = {v.key: fstats.ImageStats() for v in views}
    k = -1
    for k, images in enumerate(episode_images(ws, episode_id, views, colormap)):
        for v in views:
            writer_for(v).write(images[v.key])
            if k in sample:
                sampled[v.key].add(images[v.key])
    if k + 1 != n:
        raise ExportError(f"episode {episode_id}: {k + 1} images for {n} frames; re-ingest it")
    return {v.key: sampled[v.key].result() for v in views}


@dataclass(frozen=True)
class EncodedEpisode:
    """What the per-episode unit of an export hands to the merge: the episode's own video file
    per view (in its unit folder) and the views' image stats."""

    episode_id: str
    frames: int
    videos: dict[str, Path]
    image_stats: dict[str, dict[str, np.ndarray]]


def encode_episode(ws_root: Path, episode_id: str, views: list[View], colormap: str, fps: int, video: VideoSettings,
                   folder: Path) -> EncodedEpisode:
    """The per-episode unit of an export (any executor runs it): render and encode the episode's
    views into ``folder`` (one file per view, timestamps from 0). Its bytes depend only on these
    arguments, so the merge (``add_episode`` of a writer) gives the same dataset whichever
    process or machine encoded which episode."""
    ws = Workspace.open(ws_root)
    n = ws.frames(episode_id, ["frame_index"]).num_rows
    folder = Path(folder)
    # Not its parents: a unit that outlived its export (the driver killed, its temporary dataset
    # removed by the rerun) fails here instead of making that folder again.
    folder.mkdir(exist_ok=True)
    writers: dict[str, VideoWriter] = {}

    def writer_for(view: View) -> VideoWriter:
        if view.key not in writers:
            writers[view.key] = VideoWriter(folder / f"{view.key}.mp4", view.size[0], view.size[1], fps, video)
        return writers[view.key]

    try:
        image_stats = encode_episode_images(ws, episode_id, views, colormap, n, writer_for)
        for w in writers.values():
            w.close()
    except BaseException:
        for w in writers.values():
            w.abort()
        raise
    return EncodedEpisode(episode_id, n, {k: w.path for k, w in writers.items()}, image_stats)


def features(views: list[View], video: VideoSettings, fps: int, state_names: list[str], action_names: list[str]) -> dict[str, Any]:
    """``info.json`` ``features``: the views (with video info), state, action, then the default columns."""
    out: dict[str, Any] = {}
    for v in views:
        w, h = v.size
        out[v.key] = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"], "info": {
            "video.height": h, "video.width": w, "video.codec": video.codec, "video.pix_fmt": video.pix_fmt,
            "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}}
    out["observation.state"] = {"dtype": "float32", "shape": [len(state_names)], "names": state_names}
    out["action"] = {"dtype": "float32", "shape": [len(action_names)], "names": action_names}
    out["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for k in INT_COLUMNS:
        out[k] = {"dtype": "int64", "shape": [1], "names": None}
    return out


def write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=4) + "\n").encode())


class WriterBase:
    """State both writers keep: the dataset's shape, its task table and running totals."""

    def __init__(self, root: Path, cfg: RigConfig, views: list[View], action_names: list[str], fps: int,
                 video: VideoSettings, robot_type: str, hf_list_type: str) -> None:
        self.root = Path(root)
        self.cfg = cfg
        self.views = views
        self.fps = fps
        self.video = video
        self.robot_type = robot_type
        self.state_names = list(cfg.robot.arm_joints)
        self.action_names = action_names
        self.schema = data_schema(len(self.state_names), len(action_names), hf_list_type)
        self.tasks: dict[str, int] = {}
        self.total_frames = 0

    def _read(self, ws: Workspace, episode_id: str, encoded: EncodedEpisode) -> tuple[EpisodeData, int]:
        """The episode's numbers, checked against its encoded images, and its task index (a new task gets the next one)."""
        data = read_episode(ws, episode_id, len(self.action_names))
        if encoded.frames != data.length:
            raise ExportError(f"episode {episode_id}: {encoded.frames} images for {data.length} frames; re-ingest it")
        return data, self.tasks.setdefault(data.task, len(self.tasks))

    def features(self) -> dict[str, Any]:
        return features(self.views, self.video, self.fps, self.state_names, self.action_names)

    def write_total_stats(self, per_episode: list[dict[str, dict[str, np.ndarray]]]) -> None:
        """``meta/stats.json``: the episodes' stats aggregated as LeRobot aggregates them."""
        total = {f: fstats.aggregate([e[f] for e in per_episode]) for f in per_episode[0]}
        write_json(self.root / "meta" / "stats.json", fstats.to_json(total))

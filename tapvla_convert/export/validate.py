"""``tapvla validate``: torch-free checks of a LeRobot dataset, with a readable report.

Schema (info.json, features), counts, indices and timestamps of every data file, tasks,
every video decoding to the expected number of frames at the expected times, and stats
present and finite. Each problem names the file (and episode) it is in.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow.parquet as pq

from ..errors import ExportError

STAT_KEYS = ("min", "max", "mean", "std", "count")
QUANTILE_KEYS = ("q01", "q10", "q50", "q90", "q99")
_INFO_KEYS = ("codebase_version", "fps", "total_episodes", "total_frames", "total_tasks", "features", "data_path")


@dataclass
class Report:
    root: Path
    version: str = "?"
    checked: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def text(self) -> str:
        lines = [f"{self.root}: LeRobot dataset {self.version}"]
        lines += [f"  ok    {c}" for c in self.checked]
        lines += [f"  FAIL  {p}" for p in self.problems]
        lines.append("valid" if self.ok else f"{len(self.problems)} problem(s)")
        return "\n".join(lines)


def _finite(value: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(value, dtype=np.float64))))


def validate(root: Path) -> Report:
    root = Path(root)
    report = Report(root)
    info_path = root / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        report.problems.append(f"{info_path}: cannot be read ({exc})")
        return report
    missing = [k for k in _INFO_KEYS if k not in info]
    if missing:
        report.problems.append(f"{info_path}: missing keys {', '.join(missing)}")
        return report
    report.version = info["codebase_version"]
    if report.version != "v3.0":
        report.problems.append(f"{info_path}: codebase_version {report.version!r}; this validator reads v3.0")
        return report
    _validate_v3(root, info, report)
    return report


def _validate_v3(root: Path, info: dict[str, Any], report: Report) -> None:
    fps = info["fps"]
    features = info["features"]
    videos = [k for k, f in features.items() if f.get("dtype") == "video"]
    ep_files = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    if not ep_files:
        report.problems.append(f"{root / 'meta' / 'episodes'}: no episode metadata files")
        return
    episodes = [row for p in ep_files for row in pq.read_table(p).to_pylist()]
    episodes.sort(key=lambda e: e["episode_index"])
    if [e["episode_index"] for e in episodes] != list(range(info["total_episodes"])):
        report.problems.append(f"meta/episodes: episode indices are not 0..{info['total_episodes'] - 1}")
    if sum(e["length"] for e in episodes) != info["total_frames"]:
        report.problems.append(f"meta/episodes: lengths add up to {sum(e['length'] for e in episodes)}, "
                               f"info.json says {info['total_frames']} frames")
    tasks = pq.read_table(root / "meta" / "tasks.parquet").to_pydict()
    task_count = len(tasks.get("task_index", []))
    if task_count != info["total_tasks"]:
        report.problems.append(f"meta/tasks.parquet: {task_count} tasks, info.json says {info['total_tasks']}")
    report.checked.append(f"info.json, {len(episodes)} episodes, {task_count} tasks")
    # Data files: every episode's rows, indices and timestamps.
    frames = 0
    tables: dict[tuple[int, int], dict[str, list[Any]]] = {}
    for e in episodes:
        key = (e["data/chunk_index"], e["data/file_index"])
        if key not in tables:
            path = root / info["data_path"].format(chunk_index=key[0], file_index=key[1])
            if not path.is_file():
                report.problems.append(f"episode {e['episode_index']}: data file {path} is missing")
                continue
            tables[key] = pq.read_table(path).to_pydict()
        t = tables[key]
        rows = [i for i, ep in enumerate(t["episode_index"]) if ep == e["episode_index"]]
        where = f"episode {e['episode_index']} ({info['data_path'].format(chunk_index=key[0], file_index=key[1])})"
        if len(rows) != e["length"]:
            report.problems.append(f"{where}: {len(rows)} rows, its metadata says {e['length']}")
            continue
        fi = np.asarray([t["frame_index"][i] for i in rows])
        ts = np.asarray([t["timestamp"][i] for i in rows], dtype=np.float64)
        idx = np.asarray([t["index"][i] for i in rows])
        if not np.array_equal(fi, np.arange(len(rows))):
            report.problems.append(f"{where}: frame_index is not 0..{len(rows) - 1}")
        if np.abs(ts - fi / fps).max() > 1e-4:
            report.problems.append(f"{where}: timestamps are not frame_index / fps (max error {np.abs(ts - fi / fps).max():.2e} s)")
        if not np.array_equal(idx, np.arange(e["dataset_from_index"], e["dataset_to_index"])):
            report.problems.append(f"{where}: index does not run from dataset_from_index to dataset_to_index")
        bad_tasks = {t["task_index"][i] for i in rows} - set(tasks.get("task_index", []))
        if bad_tasks:
            report.problems.append(f"{where}: task_index {sorted(bad_tasks)} not in meta/tasks.parquet")
        for name, f in features.items():
            if f.get("dtype") in ("float32", "float64") and name in t:
                vals = [t[name][i] for i in rows]
                if not _finite(vals):
                    report.problems.append(f"{where}: {name} has NaN or infinite values")
        frames += len(rows)
    report.checked.append(f"data: {frames} frames, indices and timestamps (frame_index / fps)")
    # Videos: each episode's frames decode at the expected times.
    decoded: dict[str, dict[Path, list[float]]] = {k: {} for k in videos}
    for key in videos:
        n_checked = 0
        for e in episodes:
            path = root / info["video_path"].format(video_key=key, chunk_index=e[f"videos/{key}/chunk_index"],
                                                   file_index=e[f"videos/{key}/file_index"])
            if path not in decoded[key]:
                if not path.is_file():
                    report.problems.append(f"{key}: video {path} is missing")
                    continue
                decoded[key][path] = _frame_times(path, features[key], report)
            times = np.asarray(decoded[key][path])
            t0, t1 = e[f"videos/{key}/from_timestamp"], e[f"videos/{key}/to_timestamp"]
            inside = times[(times >= t0 - 1e-6) & (times < t1 - 1e-6)]
            expected = t0 + np.arange(e["length"]) / fps
            if inside.size != e["length"] or np.abs(inside - expected).max(initial=0) > 1e-4:
                report.problems.append(f"{key}, episode {e['episode_index']}: {inside.size} frames decode in "
                                       f"[{t0:.3f}, {t1:.3f}) s, expected {e['length']} at 1/{fps} s steps")
            n_checked += 1
        report.checked.append(f"{key}: {n_checked} episodes decode to their frames, {len(decoded[key])} file(s)")
    # Stats.
    try:
        stats = json.loads((root / "meta" / "stats.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        report.problems.append(f"meta/stats.json: cannot be read ({exc})")
        return
    for name, f in features.items():
        if f.get("dtype") == "string":
            continue
        s = stats.get(name)
        if s is None:
            report.problems.append(f"meta/stats.json: no stats for {name}")
            continue
        absent = [k for k in STAT_KEYS + QUANTILE_KEYS if k not in s]
        if absent:
            report.problems.append(f"meta/stats.json: {name} lacks {', '.join(absent)}")
        elif not all(_finite(s[k]) for k in STAT_KEYS + QUANTILE_KEYS):
            report.problems.append(f"meta/stats.json: {name} has non-finite stats")
        elif f.get("dtype") == "video" and np.asarray(s["mean"]).shape != (3, 1, 1):
            report.problems.append(f"meta/stats.json: {name} image stats should be per channel (3, 1, 1)")
    report.checked.append(f"stats: {len(stats)} features with min, max, mean, std, count, q01..q99, finite")


def _frame_times(path: Path, feature: dict[str, Any], report: Report) -> list[float]:
    try:
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            h, w = feature["shape"][0], feature["shape"][1]
            if (s.codec_context.height, s.codec_context.width) != (h, w):
                report.problems.append(f"{path}: video is {s.codec_context.width}x{s.codec_context.height}, "
                                       f"the feature says {w}x{h}")
            return [float(fr.pts * fr.time_base) for fr in c.decode(s)]
    except (av.FFmpegError, IndexError) as exc:
        report.problems.append(f"{path}: does not decode ({exc})")
        return []


def validate_or_raise(root: Path) -> Report:
    report = validate(root)
    if not report.ok:
        raise ExportError(report.text())
    return report


__all__ = ["Report", "validate", "validate_or_raise"]

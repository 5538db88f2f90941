"""Ingest: one recording -> synchronised episodes with tactile shear fields in the workspace.

Two passes over the recording keep memory flat whatever its length:

1. the small streams (joint states, gripper, camera info, split markers) are decoded in
   full, the image streams only for their stamps; the frame grid, the per-stream
   selections and the stale frames follow from these;
2. the image streams are decoded once more, and only the messages some kept frame
   uses are turned into workspace rows (the recording's own JPEG bytes, raw images
   losslessly) and, for the gels, into pooled shear, frame by frame.

A recording without flaws is read once: during pass 1, :mod:`.onepass` guesses the plan
and writes the episode as the images go by; pass 2 runs only where the real plan differs.

The unit is pure: recording + rig config + options -> workspace files and a manifest.
"""

from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from tapvla_convert import __version__
from tapvla_convert.config import RigConfig
from tapvla_convert.errors import RecordingError, TapvlaError
from tapvla_convert.geometry.calibration_io import Intrinsics, intrinsics_from_camera_info_msg
from tapvla_convert.ingest.episode_files import ImageOut, ShearTrack, check_size, image_row
from tapvla_convert.ingest.frames_table import frames_table
from tapvla_convert.ingest.onepass import OnePass
from tapvla_convert.ingest.plan import Plan, episode_id, episode_warnings, grasped_states, image_stamps_of, make_plan
from tapvla_convert.ingest.results import EpisodeResult, IngestOptions, RecordingResult, Timings
from tapvla_convert.ingest.streams import Series, Stream, check_topics, grasp_stream_name, joint_values, message_stamp, scalar_value, streams_of
from tapvla_convert.sources import open_recording
from tapvla_convert.sources.base import Recording, Stamp
from tapvla_convert.sources.file_state import FileState, check_unchanged, file_state, still_recording_hint
from tapvla_convert.tactile import ShearEstimator
from tapvla_convert.workspace import Workspace, disk_full_message, file_digest, is_disk_full, safe_name, sha256_json, write_parquet

STAGE = "ingest"


def params_key(cfg: RigConfig) -> str:
    """Hash of everything besides the recording that shapes the output."""
    return sha256_json({"rig": cfg.digest(), "tool": __version__, "stage": STAGE})


def ingest_recording(path: Path, cfg: RigConfig, ws: Workspace, recording_id: str,
                     options: IngestOptions = IngestOptions()) -> RecordingResult:
    """Ingest one recording into ``ws`` (skipped when its manifest matches); errors are reported, not raised."""
    path = Path(path)
    result = RecordingResult(path, recording_id, "failed")
    try:
        state = file_state(path)  # before the hash: a recorder still writing the file is caught at the end
        key = {"recording_xxh3": file_digest(path) if path.is_file() else _dir_digest(path), "params": params_key(cfg)}
        manifest = ws.read_manifest(STAGE, recording_id)
        if not options.force and ws.manifest_complete(manifest, key):
            assert manifest is not None
            result.status = "skipped"
            result.episodes = [EpisodeResult(e["id"], e["frames"], e["task"]) for e in manifest["episodes"]]
            result.grid_frames = manifest.get("grid_frames", 0)
            result.dropped = manifest.get("dropped", {})
            result.issues = manifest.get("issues", {})
            result.warnings = manifest.get("warnings", [])
            if options.strict and result.warnings:
                raise RecordingError(f"{result.warnings[0]}. Refused (--strict); it was ingested before without --strict")
            return result
        _run(path, cfg, ws, recording_id, key, result, state, options.strict, options.single_pass)
        result.status = "done"
    except TapvlaError as exc:
        result.error = str(exc)
    except OSError as exc:
        result.error = disk_full_message(exc, ws.root, "tapvla ingest") if is_disk_full(exc) else f"{path}: {exc}"
    except ValueError as exc:  # what a damaged file makes the readers raise
        result.error = f"{path}: {exc}"
    return result


def _dir_digest(path: Path) -> str:
    return sha256_json({p.name: file_digest(p) for p in sorted(path.iterdir()) if p.is_file()})


def _run(path: Path, cfg: RigConfig, ws: Workspace, recording_id: str, key: dict[str, Any], result: RecordingResult,
         state: FileState, strict: bool = False, single_pass: bool = True) -> None:
    timings = result.timings
    streams = streams_of(cfg)
    with open_recording(path, cfg.msg_paths, strict=strict) as rec:
        if rec.damage:
            result.warnings.append(rec.damage + still_recording_hint(state))
        check_topics(path, rec.topics(), cfg)
        metadata = rec.metadata()
        task = cfg.task.task_for(path, metadata)
        # The grasp stream's columns stay in memory: the single pass reads them back as it goes (the
        # grasp guess). The others are read back once the plan is made: their older values wait on disk.
        grasp = grasp_stream_name(cfg)
        series = {s.name: Series() if s.name == grasp else Series.spilled(ws.root) for s in streams}
        one = None
        if single_pass and OnePass.eligible(cfg, streams):
            one = OnePass(cfg, streams, series, {s.name: _image_path(ws, recording_id, s.name) for s in streams if s.image}, path,
                          ws.root)
        try:
            intrinsics, markers = _first_pass(rec, cfg, streams, series, timings, one)
            plan = make_plan(cfg, streams, series, markers, path)
            result.grid_frames = plan.grid.size
            result.dropped = plan.dropped
            result.issues = plan.issues
            if one is not None and one.finish(plan, grasped_states(cfg, plan), timings):
                outs, tracks = one.files()
                files = _commit(cfg, ws, plan, [recording_id], task, image_stamps_of(plan, [s for s in streams if s.image]),
                                outs, tracks, timings)
                result.passes = 1
            else:
                files = _second_pass(rec, cfg, ws, recording_id, streams, series, plan, task, timings)
                result.passes = 2
        except BaseException:
            if one is not None:
                one.abort()
            raise
    try:
        check_unchanged(path, state)
    except RecordingError:
        for f in files:  # complete files, but of no consistent recording: the manifest never names them
            f.unlink(missing_ok=True)
        for folder in sorted({d for f in files for d in (f.parent, f.parent.parent)}, key=lambda d: -len(d.parts)):
            if folder.is_relative_to(ws.root / "episodes") and folder != ws.root / "episodes" and not any(folder.iterdir()):
                folder.rmdir()
        raise
    episodes = [EpisodeResult(eid, n, task) for eid, n in plan.episode_sizes(recording_id)]
    result.episodes = episodes
    warnings = episode_warnings(cfg, plan, [e.id for e in episodes])
    for eid, said in warnings.items():
        for w in said:
            plan.issues[f"{eid}: {w}"] = 1
    t = time.perf_counter()
    ws.write_manifest(STAGE, recording_id, key, files, {
        "recording": str(path), "task": task, "instruction": cfg.task.instruction(task), "fps": cfg.fps,
        "grid_frames": int(plan.grid.size), "dropped": plan.dropped,
        "issues": plan.issues,
        "warnings": result.warnings,
        "episodes": [{"id": e.id, "frames": e.frames, "task": e.task, "warnings": warnings.get(e.id, [])} for e in episodes],
        "cameras": intrinsics,
        "tactile": {t.name: {"width": t.image_width, "height": t.image_height, "rows": t.grid_rows, "cols": t.grid_cols}
                    for t in cfg.tactile},
    })
    timings.write += time.perf_counter() - t


def _first_pass(rec: Recording, cfg: RigConfig, streams: list[Stream], series: dict[str, Series], timings: Timings,
                one: OnePass | None) -> tuple[dict[str, Any], list[int]]:
    """Every stream's stamps (and the small streams' values) into ``series``; the cameras' intrinsics and the
    split markers. ``one``: the single pass, fed every message as it goes by."""
    by_topic: dict[str, list[Stream]] = defaultdict(list)
    for s in streams:
        by_topic[s.source.topic].append(s)
    info_topics = {c.camera_info_topic: c.name for c in cfg.cameras if c.camera_info_topic}
    small = sorted({s.source.topic for s in streams if not s.image} | ({cfg.split.topic} if cfg.split else set()))
    intrinsics: dict[str, Any] = {c.name: _intrinsics_json(c.intrinsics, "file") for c in cfg.cameras if c.intrinsics}
    markers: list[int] = []
    image_topics = sorted({s.source.topic for s in streams if s.image})
    t = time.perf_counter()
    # A camera's intrinsics come from its first CameraInfo: read up to it, not every one (a third of the small messages).
    todo = {topic: name for topic, name in info_topics.items() if name not in intrinsics}
    if todo:
        for m in rec.messages(sorted(todo), lambda topic, i: i == 0):
            where = f"{rec.path} topic {m.topic} at log time {m.log_ns}"
            intrinsics[todo.pop(m.topic)] = _intrinsics_json(intrinsics_from_camera_info_msg(m.msg, where), m.topic)
            if not todo:
                break
    # One pass: the small streams decoded, the image streams only for their header stamps.
    grasp = grasp_stream_name(cfg)
    for m in rec.scan(small, image_topics):
        if isinstance(m, Stamp):
            for s in by_topic[m.topic]:
                ser = series[s.name]
                stamp = message_stamp(m.stamp_ns if s.source.stamp == "header" else m.log_ns, m.log_ns, s.source,
                               f"{rec.path} topic {m.topic}")
                ser.stamps.append(stamp)
                ser.logs.append(m.log_ns)
                if one is not None:
                    one.seen(s.name, stamp)
                    one.image(s.name, stamp, m.log_ns, len(ser.stamps) - 1, m.load)
            continue
        where = f"{rec.path} topic {m.topic} at log time {m.log_ns}"
        if cfg.split is not None and m.topic == cfg.split.topic:
            markers.append(int(m.log_ns if cfg.split.stamp == "log" else (m.stamp_ns or m.log_ns)))
        for s in by_topic.get(m.topic, []):
            ser = series[s.name]
            ser.stamps.append(message_stamp(m.stamp_ns, m.log_ns, s.source, where))
            ser.logs.append(m.log_ns)
            if s.name == "joint_state" or s.name == "action":
                ser.values.append(joint_values(m.msg, s.source, cfg.robot.arm_joints, where))
            else:
                ser.values.append(scalar_value(m.msg, s.source, where))
            if one is not None:
                one.seen(s.name, ser.stamps[-1])
                if s.name == grasp:
                    one.small()
    timings.read += time.perf_counter() - t - (sum(one.spent.values()) if one is not None else 0.0)
    missing = [c.name for c in cfg.cameras if c.name not in intrinsics]
    if missing:
        raise RecordingError(f"{rec.path}: no CameraInfo message for camera(s) {', '.join(missing)}")
    return intrinsics, markers


def _intrinsics_json(intr: Intrinsics, source: str) -> dict[str, Any]:
    return {"width": intr.width, "height": intr.height, "K": np.asarray(intr.K).tolist(), "D": np.asarray(intr.D).tolist(),
            "model": intr.model, "source": source}


def _second_pass(rec: Recording, cfg: RigConfig, ws: Workspace, recording_id: str, streams: list[Stream],
                 series: dict[str, Series], plan: Plan, task: str, timings: Timings) -> list[Path]:
    image_streams = [s for s in streams if s.image]
    n_seg = len(plan.segments)
    eids = [episode_id(recording_id, j, n_seg) for j in range(n_seg)]
    # Which (episode, local frame) each message (by its log-order position per stream) feeds.
    users: dict[str, dict[int, list[tuple[int, int]]]] = {}
    image_stamps = image_stamps_of(plan, image_streams)
    for s in image_streams:
        order, sel = plan.ordered[s.name].order, plan.selections[s.name]
        table: dict[int, list[tuple[int, int]]] = defaultdict(list)
        for j, seg in enumerate(plan.segments):
            for local, k in enumerate(seg):
                table[int(order[sel.index[k]])].append((j, local))
        users[s.name] = table
    outs = {(s.name, j): ImageOut(_image_path(ws, eids[j], s.name), seg.size)
            for j, seg in enumerate(plan.segments) for s in image_streams}
    tracks = {(t.name, j): _track(cfg, ws, plan, t.name, j) for t in cfg.tactile for j in range(n_seg)}
    by_topic: dict[str, list[Stream]] = defaultdict(list)
    for s in image_streams:
        by_topic[s.source.topic].append(s)
    current: dict[str, int] = {}
    sizes: dict[str, tuple[tuple[int, int], int]] = {}  # per image stream: its first (width, height) and log time

    def keep(topic: str, index: int) -> bool:
        """Decode only messages some kept frame uses (a 30 Hz camera feeds a 10 Hz grid)."""
        if any(index in users[s.name] for s in by_topic[topic]):
            current[topic] = index
            return True
        return False

    try:
        t = time.perf_counter()
        for m in rec.messages(sorted(by_topic), keep):
            timings.read += time.perf_counter() - t
            pos = current[m.topic]
            for s in by_topic[m.topic]:
                targets = users[s.name].get(pos)
                if not targets:
                    continue
                where = f"{rec.path} topic {m.topic} at log time {m.log_ns}"
                td = time.perf_counter()
                kind, name = s.name.split(":", 1)
                stamp = int(image_stamps[name][plan.segments[targets[0][0]][targets[0][1]]])
                row, rgb, size = image_row(m, kind, stamp, where)
                check_size(sizes, s.name, size, m.log_ns, where, plan.grid[0])
                timings.decode += time.perf_counter() - td
                for j, local in targets:
                    tw = time.perf_counter()
                    outs[(s.name, j)].put(local, row)
                    timings.write += time.perf_counter() - tw
                    if kind == "tactile":
                        tf = time.perf_counter()
                        assert rgb is not None
                        tracks[(name, j)].add(local, rgb, where)
                        tracks[(name, j)].advance()
                        timings.flow += time.perf_counter() - tf
            t = time.perf_counter()
        return _commit(cfg, ws, plan, eids, task, image_stamps, outs, tracks, timings)
    except BaseException:
        for out in outs.values():
            out.abort()
        raise


def _image_path(ws: Workspace, eid: str, stream: str) -> Path:
    kind, name = stream.split(":", 1)
    return ws.episode_dir(eid) / ("cameras" if kind == "camera" else "tactile") / f"{safe_name(name)}.parquet"


def _track(cfg: RigConfig, ws: Workspace, plan: Plan, name: str, j: int) -> ShearTrack:
    """The shear of gel ``name`` over episode ``j``, every grasp state known (the plan is made)."""
    seg = plan.segments[j]
    grasped = grasped_states(cfg, plan)[seg]
    silent = plan.invalid.get(name)
    return ShearTrack(ShearEstimator.from_config(cfg.tactile_sensor(name), cfg.gripper), lambda r: int(plan.grid[seg[r]]),
                      lambda r: bool(grasped[r]), None if silent is None else (lambda r: bool(silent[seg[r]])), ws.root)


def _commit(cfg: RigConfig, ws: Workspace, plan: Plan, eids: list[str], task: str, image_stamps: dict[str, np.ndarray],
            outs: dict[tuple[str, int], ImageOut], tracks: dict[tuple[str, int], ShearTrack], timings: Timings) -> list[Path]:
    """Every episode's image files put in place, then its frame table: the files to list in the manifest."""
    tw = time.perf_counter()
    files: list[Path] = []
    for (_, j), out in outs.items():
        out.commit(int(plan.segments[j].size))
        files.append(out.path)
    for j, seg in enumerate(plan.segments):
        per = {t.name: tracks[(t.name, j)].result(int(seg.size)) for t in cfg.tactile}
        path = ws.episode_dir(eids[j]) / "frames.parquet"
        write_parquet(path, frames_table(cfg, plan, j, eids[j], task, per, image_stamps))
        files.append(path)
    timings.write += time.perf_counter() - tw
    return files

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

import difflib
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pyarrow as pa

from . import __version__
from .config import RigConfig, StreamSource, ros2_type
from .episode_files import ImageOut, ShearTrack, check_size, image_row
from .errors import RecordingError, TapvlaError
from .geometry.calibration_io import intrinsics_from_camera_info_msg
from .onepass import OnePass
from .sources import open_recording
from .sources.base import Stamp
from .sources.decode import field_value
from .sync import (Ordered, Selection, clock_jumps, common_span, fill_zero_stamps, frame_grid, order_messages, select,
                   take_at)
from .tactile import ShearEstimator
from .workspace import (Workspace, disk_full_message, file_digest, is_disk_full, safe_name, sha256_json,
                        write_parquet)

STAGE = "ingest"
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


@dataclass
class Timings:
    """Seconds spent per phase (for the benchmark and the summary)."""

    read: float = 0.0
    decode: float = 0.0
    flow: float = 0.0
    write: float = 0.0

    def add(self, other: Timings) -> None:
        for k in ("read", "decode", "flow", "write"):
            setattr(self, k, getattr(self, k) + getattr(other, k))


@dataclass
class EpisodeResult:
    id: str
    frames: int
    task: str


@dataclass
class RecordingResult:
    """What happened to one recording: ``done``, ``skipped`` (already ingested) or ``failed``."""

    recording: Path
    recording_id: str
    status: str
    episodes: list[EpisodeResult] = field(default_factory=list)
    grid_frames: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    issues: dict[str, int] = field(default_factory=dict)  # flawed streams dealt with (docs/sync.md): reason -> count
    error: str | None = None
    #: A damaged recording read up to its damage: what was recovered and what is lost (--strict refuses it).
    warnings: list[str] = field(default_factory=list)
    timings: Timings = field(default_factory=Timings)
    #: How often the recording was read: 1 when the single pass held (see onepass), else 2 (0: skipped or failed early).
    passes: int = 0

    @property
    def frames(self) -> int:
        return sum(e.frames for e in self.episodes)


@dataclass(frozen=True)
class Stream:
    """A configured stream to synchronise: its role name, source and whether it carries images."""

    name: str
    source: StreamSource
    image: bool


def streams_of(cfg: RigConfig) -> list[Stream]:
    """Every stream the config synchronises, required for every frame."""
    out = [Stream("joint_state", cfg.joint_state, False)]
    for role in ("width", "command", "force"):
        src = getattr(cfg.gripper, role)
        if src is not None:
            out.append(Stream(f"gripper.{role}", src, False))
    if cfg.action.joints == "topic" and cfg.action.source is not None:
        out.append(Stream("action", cfg.action.source, False))
    out += [Stream(f"camera:{c.name}", c.stream, True) for c in cfg.cameras]
    out += [Stream(f"tactile:{t.name}", t.stream, True) for t in cfg.tactile]
    return out


def check_topics(path: Path, topics: dict[str, Any], cfg: RigConfig) -> None:
    """Fail before any work when the recording lacks a topic the config names, or has it with another type."""
    wanted: dict[str, tuple[str, str]] = {s.source.topic: (s.name, s.source.ros2_type) for s in streams_of(cfg)}
    for cam in cfg.cameras:
        if cam.camera_info_topic:
            wanted[cam.camera_info_topic] = (f"camera:{cam.name} intrinsics", "sensor_msgs/msg/CameraInfo")
    if cfg.split is not None:
        wanted[cfg.split.topic] = ("split", ros2_type(cfg.split.type) if cfg.split.type else "")
    problems = []
    for topic, (role, msgtype) in sorted(wanted.items()):
        info = topics.get(topic)
        if info is None:
            guess = _closest_topic(topic, msgtype, topics, set(wanted))
            problems.append(f"topic {topic} ({role}) is missing" + (f" (did you mean {guess}?)" if guess else ""))
        elif msgtype and info.msgtype != msgtype:
            problems.append(f"topic {topic} ({role}) has type {info.msgtype}, the config expects {msgtype}")
        elif info.count == 0:
            problems.append(f"topic {topic} ({role}) has no messages")
    if problems:
        have = "\n".join(f"    {t}  [{topics[t].msgtype}, {topics[t].count} messages]" for t in sorted(topics))
        raise RecordingError(f"{path}: " + "; ".join(problems) + f".\n  The recording has:\n{have}")


def _closest_topic(topic: str, msgtype: str, topics: dict[str, Any], wanted: set[str]) -> str | None:
    """The recording's topic of the same type, not named elsewhere in the config, most like ``topic`` (a rename)."""
    same = [t for t, info in topics.items() if t not in wanted and (not msgtype or info.msgtype == msgtype)]
    close = difflib.get_close_matches(topic, same, n=1, cutoff=0.4)
    return close[0] if close else None


# --------------------------------------------------------------------------- values of small streams

def _joint_values(msg: object, src: StreamSource, joints: tuple[str, ...], where: str) -> np.ndarray:
    values = np.asarray(field_value(msg, src.field or "position", where), dtype=np.float64).ravel()
    if src.ros2_type == "sensor_msgs/msg/JointState":
        names = list(getattr(msg, "name"))
        wanted = src.names or joints
        try:
            idx = [names.index(j) for j in wanted]
        except ValueError:
            missing = [j for j in wanted if j not in names]
            raise RecordingError(f"{where}: joints {', '.join(missing)} are not in the message (it has {', '.join(names)})") from None
        if values.size < len(names):
            raise RecordingError(f"{where}: {src.field or 'position'} has {values.size} values for {len(names)} joint names")
        return values[idx]
    n = len(joints)
    if values.size < n:
        raise RecordingError(f"{where}: field {src.field} has {values.size} values, the robot has {n} arm joints")
    return values[:n]


def _scalar_value(msg: object, src: StreamSource, where: str) -> float:
    default = "position" if src.ros2_type == "sensor_msgs/msg/JointState" else "data"
    values = np.asarray(field_value(msg, src.field or default, where), dtype=np.float64).ravel()
    if values.size == 0:
        raise RecordingError(f"{where}: field {src.field or default} is empty")
    reduce = src.reduce
    if reduce == "sum":
        v = float(values.sum())
    elif reduce == "mean":
        v = float(values.mean())
    elif reduce in ("first", "none"):
        if reduce == "none" and values.size != 1:
            raise RecordingError(f"{where}: field {src.field or default} has {values.size} values; set reduce: sum, mean or first")
        v = float(values[0])
    else:
        raise RecordingError(f"{where}: unknown reduce {reduce!r}")
    return v * src.scale


def _stamp(stamp_ns: int | None, log_ns: int, src: StreamSource, where: str) -> int:
    if src.stamp == "log":
        return int(log_ns)
    if stamp_ns is None:
        raise RecordingError(f"{where}: the message has no header stamp; set stamp: log for this stream")
    return int(stamp_ns)


@dataclass
class _Series:
    """One stream's messages: stamps and log times in log order, and values when the stream is small."""

    stamps: list[int] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    logs: list[int] = field(default_factory=list)


def _ordered(s: Stream, ser: _Series, cfg: RigConfig, path: Path, issues: dict[str, int]) -> Ordered:
    """A stream's messages in stamp order with its flawed stamps and values dealt with (see docs/sync.md)."""
    stamps = np.asarray(ser.stamps, dtype=np.int64)
    logs = np.asarray(ser.logs, dtype=np.int64)
    if s.source.stamp == "header":
        stamps, zero = fill_zero_stamps(stamps, logs)
        if zero:
            issues[f"{s.name}: header stamp 0 (log time less the stream's latency used)"] = zero
        jumps = clock_jumps(stamps, logs, int(round(cfg.sync.clock_jump_s * 1e9)))
        if jumps:
            j = jumps[0]
            more = f" (and {len(jumps) - 1} more time(s))" if len(jumps) > 1 else ""
            raise RecordingError(
                f"{path}: topic {s.source.topic} ({s.name}): the header clock steps by {j.step_ns / 1e9:+.3f} s against the "
                f"log clock at message {j.index} (log time {j.log_ns} ns){more}, beyond sync.clock_jump_s "
                f"{cfg.sync.clock_jump_s:g} s, so its stamps cannot be matched with the other streams'. Set stamp: log "
                "for this stream, or record again with the clocks synchronised")
    valid = None
    if not s.image and ser.values:
        v = np.asarray(ser.values, dtype=np.float64).reshape(len(ser.values), -1)
        valid = np.isfinite(v).all(axis=1)
    o = order_messages(stamps, valid)
    if o.out_of_order:
        issues[f"{s.name}: out-of-order stamps (sorted by stamp)"] = o.out_of_order
    if o.duplicates:
        issues[f"{s.name}: duplicate stamps (first kept)"] = o.duplicates
    return o


# --------------------------------------------------------------------------- the unit

@dataclass(frozen=True)
class IngestOptions:
    force: bool = False
    strict: bool = False  # a damaged recording (read up to its damage otherwise) is an error
    #: False: always read the images in a second pass (the reference the single pass is tested against; see onepass).
    single_pass: bool = True


def params_key(cfg: RigConfig) -> str:
    """Hash of everything besides the recording that shapes the output."""
    return sha256_json({"rig": cfg.digest(), "tool": __version__, "stage": STAGE})


def ingest_recording(path: Path, cfg: RigConfig, ws: Workspace, recording_id: str,
                     options: IngestOptions = IngestOptions()) -> RecordingResult:
    """Ingest one recording into ``ws`` (skipped when its manifest matches); errors are reported, not raised."""
    path = Path(path)
    result = RecordingResult(path, recording_id, "failed")
    try:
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
        _run(path, cfg, ws, recording_id, key, result, options.strict, options.single_pass)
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
         strict: bool = False, single_pass: bool = True) -> None:
    timings = result.timings
    streams = streams_of(cfg)
    with open_recording(path, cfg.msg_paths, strict=strict) as rec:
        if rec.damage:
            result.warnings.append(rec.damage)
        check_topics(path, rec.topics(), cfg)
        metadata = rec.metadata()
        task = cfg.task.task_for(path, metadata)
        series = {s.name: _Series() for s in streams}
        one = None
        if single_pass and OnePass.eligible(cfg, streams):
            one = OnePass(cfg, streams, series, {s.name: _image_path(ws, recording_id, s.name) for s in streams if s.image}, path)
        try:
            intrinsics, markers = _first_pass(rec, cfg, streams, series, timings, one)
            plan = _plan(cfg, streams, series, markers, path)
            result.grid_frames = plan.grid.size
            result.dropped = plan.dropped
            result.issues = plan.issues
            if one is not None and one.finish(plan, _grasped(cfg, plan), timings):
                outs, tracks = one.files()
                files = _commit(cfg, ws, plan, [recording_id], task, _image_stamps(plan, [s for s in streams if s.image]),
                                outs, tracks, timings)
                result.passes = 1
            else:
                files = _second_pass(rec, cfg, ws, recording_id, streams, series, plan, task, timings)
                result.passes = 2
        except BaseException:
            if one is not None:
                one.abort()
            raise
    episodes = [EpisodeResult(eid, n, task) for eid, n in plan.episode_sizes(recording_id)]
    result.episodes = episodes
    warnings = _episode_warnings(cfg, plan, [e.id for e in episodes])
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


def _first_pass(rec: Any, cfg: RigConfig, streams: list[Stream], series: dict[str, _Series], timings: Timings,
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
    grasp = f"gripper.{cfg.gripper.grasped.source}"
    for m in rec.scan(small, image_topics):
        if isinstance(m, Stamp):
            for s in by_topic[m.topic]:
                ser = series[s.name]
                stamp = _stamp(m.stamp_ns if s.source.stamp == "header" else m.log_ns, m.log_ns, s.source,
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
            ser.stamps.append(_stamp(m.stamp_ns, m.log_ns, s.source, where))
            ser.logs.append(m.log_ns)
            if s.name == "joint_state" or s.name == "action":
                ser.values.append(_joint_values(m.msg, s.source, cfg.robot.arm_joints, where))
            else:
                ser.values.append(_scalar_value(m.msg, s.source, where))
            if one is not None:
                one.seen(s.name, ser.stamps[-1])
                if s.name == grasp:
                    one.small()
    timings.read += time.perf_counter() - t - (sum(one.spent.values()) if one is not None else 0.0)
    missing = [c.name for c in cfg.cameras if c.name not in intrinsics]
    if missing:
        raise RecordingError(f"{rec.path}: no CameraInfo message for camera(s) {', '.join(missing)}")
    return intrinsics, markers


def _intrinsics_json(intr: Any, source: str) -> dict[str, Any]:
    return {"width": intr.width, "height": intr.height, "K": np.asarray(intr.K).tolist(), "D": np.asarray(intr.D).tolist(),
            "model": intr.model, "source": source}


@dataclass
class _Plan:
    """The frame grid, each stream's selection, and the kept frames cut into episodes."""

    grid: np.ndarray
    selections: dict[str, Selection]
    segments: list[np.ndarray]  # grid indices of each episode's frames
    nexts: list[np.ndarray]  # grid index of the next kept frame of each (the action's target state)
    dropped: dict[str, int]
    values: dict[str, np.ndarray]
    small: dict[str, tuple[np.ndarray, np.ndarray]]  # stamp-sorted (stamps, values) of the non-image streams
    ordered: dict[str, Ordered]  # every stream's usable messages in stamp order
    invalid: dict[str, np.ndarray]  # per tactile sensor with silent_policy invalid: its silent grid frames
    issues: dict[str, int]  # flaws found and dealt with: reason -> count

    def value_at(self, cfg: RigConfig, name: str, stamps: np.ndarray) -> np.ndarray:
        """A small stream's value at arbitrary stamps (e.g. the joints when a camera image was taken)."""
        src = {s.name: s.source for s in streams_of(cfg)}[name]
        st, values = self.small[name]
        sel = select(st, stamps, src.policy, int(round(src.tolerance_s * 1e9)))
        return take_at(st, values, stamps, sel, src.policy)

    def episode_sizes(self, recording_id: str) -> list[tuple[str, int]]:
        return [(episode_id(recording_id, j, len(self.segments)), int(seg.size)) for j, seg in enumerate(self.segments)]


def episode_id(recording_id: str, index: int, count: int) -> str:
    return recording_id if count == 1 else f"{recording_id}-s{index:02d}"


def _plan(cfg: RigConfig, streams: list[Stream], series: dict[str, _Series], markers: list[int], path: Path) -> _Plan:
    issues: dict[str, int] = {}
    ordered = {s.name: _ordered(s, series[s.name], cfg, path, issues) for s in streams}
    try:
        t0, t1 = common_span({name: o.stamps for name, o in ordered.items()})
    except RecordingError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    if cfg.sync.start == "first_message":
        # The grid starts at the first message of any stream; frames before every stream is
        # present are stale and get sync.stale_policy like any other stale frame.
        t0 = min(int(o.stamps[0]) for o in ordered.values())
    for s in streams:
        o = ordered[s.name]
        if o.invalid:
            assert o.first_invalid_ns is not None
            issues[f"{s.name}: NaN or infinite values (messages set aside, first at {(o.first_invalid_ns - t0) / 1e9:.3f} s)"] = o.invalid
    grid = frame_grid(t0, t1, cfg.fps)
    selections: dict[str, Selection] = {}
    stale_any = np.zeros(grid.size, dtype=bool)  # frames dropped (sync.stale_policy)
    silent_cut = np.zeros(grid.size, dtype=bool)  # frames dropped, episode split (a tactile silent_policy split)
    invalid: dict[str, np.ndarray] = {}
    dropped: dict[str, int] = {}
    silent = {f"tactile:{t.name}": t.silent_policy for t in cfg.tactile}
    for s in streams:
        stamps = ordered[s.name].stamps
        sel = select(stamps, grid, s.source.policy, int(round(s.source.tolerance_s * 1e9)))
        rule = silent.get(s.name)
        if rule == "hold" and sel.stale.any():
            last = select(stamps, grid, "hold", np.iinfo(np.int64).max)
            held = sel.stale & ~last.stale
            issues[f"{s.name}: silent, last image held"] = int(held.sum())
            sel = Selection(np.where(held, last.index, sel.index), sel.stale & last.stale)
        elif rule == "invalid":
            invalid[s.name.split(":", 1)[1]] = sel.stale
            if sel.stale.any():
                issues[f"{s.name}: silent, frames marked invalid (tactile_valid false)"] = int(sel.stale.sum())
            sel = Selection(sel.index, np.zeros(grid.size, dtype=bool))
        selections[s.name] = sel
        if sel.stale.any():
            dropped[f"stale {s.name}"] = int(sel.stale.sum())
        if rule == "split":
            silent_cut |= sel.stale
        else:
            stale_any |= sel.stale
    if stale_any.any() and cfg.sync.stale_policy == "fail":
        k = int(np.argmax(stale_any))
        bad = [s.name for s in streams if selections[s.name].stale[k] and silent.get(s.name) != "split"]
        raise RecordingError(f"{path}: at {(grid[k] - t0) / 1e9:.3f} s (frame {k}) stream(s) {', '.join(bad)} are stale "
                             "beyond their tolerance (sync.stale_policy: fail)")
    values: dict[str, np.ndarray] = {}
    small: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for s in streams:
        if not s.image:
            o = ordered[s.name]
            small[s.name] = (o.stamps, np.asarray(series[s.name].values, dtype=np.float64)[o.order])
            values[s.name] = take_at(*small[s.name], grid, selections[s.name], s.source.policy)
    # Cut into episodes: stale frames are dropped (and, with split, end an episode); markers split too.
    keep = ~(stale_any | silent_cut)
    cut = np.zeros(grid.size, dtype=bool)
    splitting = silent_cut | (stale_any if cfg.sync.stale_policy == "split" else False)
    cut[1:] |= splitting[:-1] & ~splitting[1:]
    for m in markers:
        k = int(np.searchsorted(grid, m))
        if 0 < k < grid.size:
            cut[k] = True
    kept = np.flatnonzero(keep)
    segments = [seg for seg in np.split(kept, np.flatnonzero(cut[kept][1:]) + 1) if seg.size]
    nexts = [np.append(seg[1:], seg[-1]) for seg in segments]
    if cfg.action.joints == "delta_next":
        # The last frame of an episode has no next state: it lends its state to the one before, then goes.
        short = sum(1 for seg in segments if seg.size < 2)
        if short:
            dropped["episode shorter than 2 frames"] = short
        nexts = [seg[1:] for seg in segments if seg.size >= 2]
        segments = [seg[:-1] for seg in segments if seg.size >= 2]
        if segments:
            dropped["last frame (no next state for the action)"] = len(segments)
    # Too short to train on (a policy predicts a chunk of actions): refused, the others go on.
    n_min = cfg.sync.min_episode_frames
    refused = [(seg, nxt) for seg, nxt in zip(segments, nexts) if seg.size < n_min]
    for seg, _ in refused:
        issues[f"episode at {(grid[seg[0]] - t0) / 1e9:.3f}-{(grid[seg[-1]] - t0) / 1e9:.3f} s refused: "
               f"{seg.size} frames < sync.min_episode_frames {n_min}"] = int(seg.size)
    if refused:
        dropped[f"episode shorter than {n_min} frames (sync.min_episode_frames)"] = sum(int(seg.size) for seg, _ in refused)
        nexts = [nxt for seg, nxt in zip(segments, nexts) if seg.size >= n_min]
        segments = [seg for seg in segments if seg.size >= n_min]
    if not segments:
        why = ", ".join(f"{k}: {v}" for k, v in sorted(dropped.items())) or "empty grid"
        raise RecordingError(f"{path}: no episode of at least {n_min} frames (sync.min_episode_frames) has every stream "
                             f"within tolerance ({why})")
    return _Plan(grid, selections, segments, nexts, dropped, values, small, ordered, invalid, issues)


def _frames_table(cfg: RigConfig, plan: _Plan, j: int, eid: str, task: str,
                  shear: dict[str, tuple[list[np.ndarray], list[bool], list[int]]], image_stamps: dict[str, np.ndarray]
                  ) -> pa.Table:
    grid = plan.grid
    seg, nxt = plan.segments[j], plan.nexts[j]
    n_arm = len(cfg.robot.arm_joints)
    q_all = plan.values["joint_state"]
    q = q_all[seg]
    cols: dict[str, pa.Array] = {
        "episode_id": pa.array([eid] * seg.size, pa.string()),
        "frame_index": pa.array(np.arange(seg.size, dtype=np.int64)),
        "timestamp_ns": pa.array(grid[seg]),
        "time_s": pa.array((grid[seg] - grid[seg[0]]) / 1e9),
        "task": pa.array([task] * seg.size, pa.string()),
        "instruction": pa.array([cfg.task.instruction(task)] * seg.size, pa.string()),
        "joint_positions": _fixed(q, n_arm, pa.float64()),
    }
    width = plan.values.get("gripper.width")
    command = plan.values.get("gripper.command")
    if width is not None:
        cols["gripper_width"] = pa.array(width[seg])
    if command is not None:
        cols["gripper_command"] = pa.array(command[seg])
    grasped = _grasped(cfg, plan)
    cols["grasped"] = pa.array(grasped[seg])
    if cfg.action.joints == "delta_next":
        joints_action = q_all[nxt] - q
    elif cfg.action.joints == "topic":
        joints_action = plan.values["action"][seg]
    else:
        joints_action = np.zeros((seg.size, 0))
    parts = [joints_action]
    if cfg.action.gripper == "command" and command is not None:
        parts.append((command[seg] > 0.5).astype(np.float64)[:, None])
    elif cfg.action.gripper == "width_threshold":
        parts.append(grasped[seg].astype(np.float64)[:, None])
    action = np.concatenate(parts, axis=1)
    cols["action"] = _fixed(action, action.shape[1], pa.float64())
    for name, stamps in image_stamps.items():
        cols[f"stamp_ns.{name}"] = pa.array(stamps[seg])
    for cam in cfg.cameras:
        # The robot when this camera's image was taken: what its annotation must be drawn for.
        at = image_stamps[cam.name][seg]
        cols[f"camera_joint_positions.{cam.name}"] = _fixed(plan.value_at(cfg, "joint_state", at), n_arm, pa.float64())
        if width is not None:
            cols[f"camera_gripper_width.{cam.name}"] = pa.array(plan.value_at(cfg, "gripper.width", at))
    for t in cfg.tactile:
        pooled, resets, base_frames = shear[t.name]
        cols[f"shear.{t.name}"] = _fixed(np.asarray(pooled, dtype=np.float32).reshape(seg.size, -1),
                                         t.grid_rows * t.grid_cols * 2, pa.float32())
        cols[f"base_reset.{t.name}"] = pa.array(resets, pa.bool_())
        cols[f"base_frame.{t.name}"] = pa.array(base_frames, pa.int64())
        silent = plan.invalid.get(t.name)
        cols[f"tactile_valid.{t.name}"] = pa.array(np.ones(seg.size, bool) if silent is None else ~silent[seg], pa.bool_())
    return pa.table(cols)


def _episode_warnings(cfg: RigConfig, plan: _Plan, eids: list[str]) -> dict[str, list[str]]:
    """What an episode's user should know though nothing was dropped: for now, a grasp that never happens."""
    grasped = _grasped(cfg, plan)
    rule = cfg.gripper.grasped
    out: dict[str, list[str]] = {}
    for eid, seg in zip(eids, plan.segments):
        if not grasped[seg].any():
            out[eid] = [f"no grasp: the gripper never closed (gripper.grasped: {rule.source} {rule.when} {rule.threshold:g}), "
                        "so the tactile base was never reset"]
    return out


def _grasped(cfg: RigConfig, plan: _Plan) -> np.ndarray:
    rule = cfg.gripper.grasped
    return rule.grasped(plan.values[f"gripper.{rule.source}"])


def _fixed(values: np.ndarray, size: int, typ: pa.DataType) -> pa.FixedSizeListArray:
    flat = pa.array(np.ascontiguousarray(values).reshape(-1), typ)
    return pa.FixedSizeListArray.from_arrays(flat, size)


def _second_pass(rec: Any, cfg: RigConfig, ws: Workspace, recording_id: str, streams: list[Stream],
                 series: dict[str, _Series], plan: _Plan, task: str, timings: Timings) -> list[Path]:
    image_streams = [s for s in streams if s.image]
    n_seg = len(plan.segments)
    eids = [episode_id(recording_id, j, n_seg) for j in range(n_seg)]
    # Which (episode, local frame) each message (by its log-order position per stream) feeds.
    users: dict[str, dict[int, list[tuple[int, int]]]] = {}
    image_stamps = _image_stamps(plan, image_streams)
    for s in image_streams:
        order, sel = plan.ordered[s.name].order, plan.selections[s.name]
        table: dict[int, list[tuple[int, int]]] = defaultdict(list)
        for j, seg in enumerate(plan.segments):
            for local, k in enumerate(seg):
                table[int(order[sel.index[k]])].append((j, local))
        users[s.name] = table
    outs = {(s.name, j): ImageOut(_image_path(ws, eids[j], s.name), seg.size)
            for j, seg in enumerate(plan.segments) for s in image_streams}
    tracks = {(t.name, j): _track(cfg, plan, t.name, j) for t in cfg.tactile for j in range(n_seg)}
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


def _image_stamps(plan: _Plan, image_streams: list[Stream]) -> dict[str, np.ndarray]:
    """Per camera / gel: the stamp of the image each grid frame takes."""
    return {s.name.split(":", 1)[1]: plan.ordered[s.name].stamps[plan.selections[s.name].index] for s in image_streams}


def _image_path(ws: Workspace, eid: str, stream: str) -> Path:
    kind, name = stream.split(":", 1)
    return ws.episode_dir(eid) / ("cameras" if kind == "camera" else "tactile") / f"{safe_name(name)}.parquet"


def _track(cfg: RigConfig, plan: _Plan, name: str, j: int) -> ShearTrack:
    """The shear of gel ``name`` over episode ``j``, every grasp state known (the plan is made)."""
    seg = plan.segments[j]
    grasped = _grasped(cfg, plan)[seg]
    silent = plan.invalid.get(name)
    return ShearTrack(ShearEstimator.from_config(cfg.tactile_sensor(name), cfg.gripper), lambda r: int(plan.grid[seg[r]]),
                      lambda r: bool(grasped[r]), None if silent is None else (lambda r: bool(silent[seg[r]])))


def _commit(cfg: RigConfig, ws: Workspace, plan: _Plan, eids: list[str], task: str, image_stamps: dict[str, np.ndarray],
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
        write_parquet(path, _frames_table(cfg, plan, j, eids[j], task, per, image_stamps))
        files.append(path)
    timings.write += time.perf_counter() - tw
    return files


def iter_recordings(inputs: list[Path]) -> Iterator[Path]:
    """Recordings named directly, or found in folders (``.mcap``, ``.bag``, ``.db3`` files and rosbag2 folders)."""
    for p in inputs:
        p = Path(p)
        if p.is_dir() and (p / "metadata.yaml").is_file():
            yield p
        elif p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.suffix in (".mcap", ".bag") and q.is_file()
                           and not (q.parent / "metadata.yaml").is_file())
            bag_dirs = sorted(q.parent for q in p.rglob("metadata.yaml"))
            if not found and not bag_dirs:
                raise RecordingError(f"{p}: no recordings (.mcap, .bag, rosbag2 folders) in this folder")
            yield from found
            yield from bag_dirs
        elif p.is_file():
            yield p
        else:
            raise RecordingError(f"{p}: no such file or folder")


def recording_ids(paths: list[Path]) -> list[str]:
    """A stable, unique, file-system-safe id per recording: its stem, disambiguated by its folder when needed."""
    stems = [safe_name(p.stem if p.is_file() else p.name) for p in paths]
    ids = []
    for p, stem in zip(paths, stems):
        if stems.count(stem) > 1:
            stem = f"{stem}-{sha256_json(str(p.resolve()))[:8]}"
        ids.append(stem)
    return ids


def ingest_job(path: Path, rig_path: Path, ws_root: Path, recording_id: str, force: bool,
               strict: bool = False) -> RecordingResult:
    """The unit an executor runs: everything from picklable arguments (the config is read in the worker)."""
    from .config import load_rig

    cfg = load_rig(rig_path)
    return ingest_recording(path, cfg, Workspace(ws_root), recording_id, IngestOptions(force=force, strict=strict))


def preflight(paths: list[Path], cfg: RigConfig, strict: bool = False) -> dict[Path, str]:
    """Open every recording and check its topics before any work: the failures, by recording."""
    failures: dict[Path, str] = {}
    for p in paths:
        try:
            with open_recording(p, cfg.msg_paths, strict=strict) as rec:
                check_topics(p, rec.topics(), cfg)
                cfg.task.task_for(p, rec.metadata())
        except TapvlaError as exc:
            failures[p] = str(exc)
        except (OSError, ValueError) as exc:
            failures[p] = f"{p}: {exc}"
    return failures

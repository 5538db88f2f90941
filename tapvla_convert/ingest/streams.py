"""The streams ingest synchronises: which the config names, whether the recording has them, and
how each message becomes a stamp and a value (joints, a gripper scalar) before the plan is made."""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tapvla_convert.config import RigConfig, StreamSource, ros2_type
from tapvla_convert.errors import RecordingError
from tapvla_convert.ingest.sync import Ordered, clock_jumps, fill_zero_stamps, order_messages
from tapvla_convert.sources.base import TopicInfo
from tapvla_convert.sources.decode import field_value
from tapvla_convert.util.columns import FloatRows, Int64Column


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


def grasp_stream_name(cfg: RigConfig) -> str:
    """The name of the stream the grasp state is read from (``gripper.grasped.source``)."""
    return f"gripper.{cfg.gripper.grasped.source}"


def check_topics(path: Path, topics: dict[str, TopicInfo], cfg: RigConfig) -> None:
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


def _closest_topic(topic: str, msgtype: str, topics: dict[str, TopicInfo], wanted: set[str]) -> str | None:
    """The recording's topic of the same type, not named elsewhere in the config, most like ``topic`` (a rename)."""
    same = [t for t, info in topics.items() if t not in wanted and (not msgtype or info.msgtype == msgtype)]
    close = difflib.get_close_matches(topic, same, n=1, cutoff=0.4)
    return close[0] if close else None


# --------------------------------------------------------------------------- values of small streams

def joint_values(msg: object, src: StreamSource, joints: tuple[str, ...], where: str) -> np.ndarray:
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


def scalar_value(msg: object, src: StreamSource, where: str) -> float:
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


def message_stamp(stamp_ns: int | None, log_ns: int, src: StreamSource, where: str) -> int:
    if src.stamp == "log":
        return int(log_ns)
    if stamp_ns is None:
        raise RecordingError(f"{where}: the message has no header stamp; set stamp: log for this stream")
    return int(stamp_ns)


@dataclass
class Series:
    """One stream's messages: stamps and log times in log order, and values when the stream is small
    (compact columns: a long recording has hundreds of thousands of messages)."""

    stamps: Int64Column = field(default_factory=Int64Column)
    values: FloatRows = field(default_factory=FloatRows)
    logs: Int64Column = field(default_factory=Int64Column)

    @classmethod
    def spilled(cls, folder: Path) -> "Series":
        """Columns that keep their older values in nameless files in ``folder`` (``util/columns.py``)."""
        return cls(Int64Column(folder), FloatRows(folder), Int64Column(folder))


def _times(values: Int64Column, s: Stream, what: str, path: Path) -> np.ndarray:
    """Times as int64 ns; a time past 2**63 ns (year 2262: a container's uint64 log time gone bad) is refused."""
    try:
        return values.array()
    except OverflowError:
        bad = next(i for i, v in enumerate(values) if not -(2**63) <= v < 2**63)
        raise RecordingError(f"{path}: topic {s.source.topic} ({s.name}): message {bad} has the {what} {values[bad]} ns, "
                             "past 2**63 ns (the year 2262); the recording's times are damaged") from None


def ordered_stream(s: Stream, ser: Series, cfg: RigConfig, path: Path, issues: dict[str, int]) -> Ordered:
    """A stream's messages in stamp order with its flawed stamps and values dealt with (see docs/sync.md)."""
    stamps = _times(ser.stamps, s, "stamp", path)
    logs = _times(ser.logs, s, "log time", path)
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
    if not s.image and len(ser.values):
        v = ser.values.array().reshape(len(ser.values), -1)
        valid = np.isfinite(v).all(axis=1)
    o = order_messages(stamps, valid)
    if o.out_of_order:
        issues[f"{s.name}: out-of-order stamps (sorted by stamp)"] = o.out_of_order
    if o.duplicates:
        issues[f"{s.name}: duplicate stamps (first kept)"] = o.duplicates
    return o

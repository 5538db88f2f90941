"""What a recording holds: topics, types, rates, latency, gaps.

``inspect_recording(path)`` reads every message's header stamp and log time (without decoding
payloads where the message layout allows) and one sample message of each topic the rig config
could use (images, joint states, camera info), and returns an :class:`InspectReport`.
``format_report`` prints it as a table; :mod:`.scaffold` turns reports into a draft rig config.

Per topic, the time base is the header stamp when every message has a non-zero one, else the
log time. Rate = 1 / median inter-arrival; a gap is an inter-arrival longer than
``GAP_FACTOR`` x the median. The offset is log time - header stamp (transport latency, or a
clock mismatch when it is large).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from tapvla_convert.errors import RecordingError
from tapvla_convert.sources.file_state import check_unchanged, file_state
from tapvla_convert.sources import Recording, decode_image, field_value, open_recording
from tapvla_convert.util.image_size import encoded_size
from tapvla_convert.sources.decode import is_compressed_image
from tapvla_convert.ingest.sync import clock_jumps

#: An inter-arrival longer than this many median inter-arrivals is listed as a gap.
GAP_FACTOR = 3.0
#: A median |log - header| above this is reported as header stamps on another clock.
CLOCK_MISMATCH_S = 10.0
#: A step of the header clock against the log clock above this is a clock jump (as sync.clock_jump_s defaults).
CLOCK_JUMP_S = 1.0
#: Image messages per topic whose size is read (first, last and evenly between): a size change shows.
SIZE_SAMPLES = 16
#: At most this many gaps are kept per topic (the count is kept in full).
MAX_GAPS = 50

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
JOINT_STATE = "sensor_msgs/msg/JointState"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
FRANKA_STATE = "franka_msgs/msg/FrankaState"
SAMPLED = (IMAGE, COMPRESSED, JOINT_STATE, CAMERA_INFO, FRANKA_STATE)


@dataclass(frozen=True)
class Gap:
    """An inter-arrival longer than ``GAP_FACTOR`` x the median: after ``after_s`` (log time from the recording start)."""

    after_s: float
    length_s: float


@dataclass(frozen=True)
class TopicReport:
    name: str
    msgtype: str
    count: int
    #: ``"header"`` or ``"log"``: what the rate, span and gaps are measured on ("" when there are no messages).
    time_base: str = ""
    rate_hz: float | None = None
    #: (count - 1) / span: differs from ``rate_hz`` for bursty streams.
    mean_rate_hz: float | None = None
    median_dt_s: float | None = None
    p99_dt_s: float | None = None
    duration_s: float | None = None
    offset_median_s: float | None = None
    offset_p99_s: float | None = None
    gap_count: int = 0
    gaps: tuple[Gap, ...] = ()
    #: From one sample message: width, height, encoding / format, joint names, frame_id ...
    details: Mapping[str, Any] = field(default_factory=dict)
    #: Why the topic's messages cannot be decoded (or its sample is unusable), if so.
    problem: str | None = None
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class InspectReport:
    path: Path
    kind: str
    start_ns: int | None
    end_ns: int | None
    message_count: int
    topics: tuple[TopicReport, ...]
    metadata: Mapping[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    @property
    def duration_s(self) -> float | None:
        if self.start_ns is None or self.end_ns is None:
            return None
        return (self.end_ns - self.start_ns) / 1e9

    def topic(self, name: str) -> TopicReport:
        for t in self.topics:
            if t.name == name:
                return t
        raise KeyError(name)


# --------------------------------------------------------------------------- analysis


def inspect_recording(path: Path, msg_paths: Sequence[Path] = (), strict: bool = False) -> InspectReport:
    """Open ``path`` and report on every topic (see the module doc); a damaged file's report says so (``strict``: fails)."""
    state = file_state(Path(path))
    with open_recording(Path(path), msg_paths, strict=strict) as rec:
        report = _inspect(rec)
    check_unchanged(Path(path), state, "inspect")
    return report


def _inspect(rec: Recording) -> InspectReport:
    infos = rec.topics()
    problems: dict[str, str] = {}
    readable: list[str] = []
    for name, info in infos.items():
        if info.count == 0:
            continue
        try:
            rec.stamps([name])  # checks the topic's definition; reads nothing
        except RecordingError as exc:
            problems[name] = str(exc)
        else:
            readable.append(name)
    stamps: dict[str, list[int | None]] = {n: [] for n in infos}
    logs: dict[str, list[int]] = {n: [] for n in infos}
    for s in rec.stamps(readable, header=True):
        stamps[s.topic].append(s.stamp_ns)
        logs[s.topic].append(s.log_ns)
    unreadable = [n for n in problems]
    for s in rec.stamps(unreadable, header=False):
        logs[s.topic].append(s.log_ns)
    details = _samples(rec, [n for n in readable if infos[n].msgtype in SAMPLED])
    resized = _size_changes(rec, infos, [n for n in readable if infos[n].msgtype in (IMAGE, COMPRESSED)])
    start = rec.start_ns
    reports = []
    for name, info in infos.items():
        if max(logs[name], default=0) >= 2**63:  # a container's uint64 log time gone bad: no int64 ns holds it
            raise RecordingError(f"{rec.path}: topic {name}: a message has the log time {max(logs[name])} ns, past 2**63 ns "
                                 "(the year 2262); the recording's times are damaged")
        detail, sample_problem = details.get(name, ({}, None))
        report = _topic_report(name, info.msgtype, logs[name], stamps[name], start, detail, problems.get(name) or sample_problem)
        if name in resized:
            report = replace(report, notes=report.notes + (resized[name],))
        reports.append(report)
    notes = ([f"DAMAGED: {rec.damage}"] if rec.damage else []) + list(dict.fromkeys(rec.notes))
    mismatched = [t.name for t in reports if any("clock" in n for n in t.notes)]
    if mismatched:
        notes.append(
            f"header stamps of {', '.join(mismatched)} are not on the recorder's clock (simulation time, or an unsynchronised device); "
            "synchronise such streams on 'log' time, or all streams on 'header' time of one clock"
        )
    return InspectReport(
        path=rec.path,
        kind=rec.kind,
        start_ns=start,
        end_ns=rec.end_ns,
        message_count=sum(i.count for i in infos.values()),
        topics=tuple(reports),
        metadata=dict(rec.metadata()),
        notes=tuple(notes),
    )


def _samples(rec: Recording, topics: list[str]) -> dict[str, tuple[dict[str, Any], str | None]]:
    """Details of the first message of each topic, read in one pass that stops when all are seen."""
    out: dict[str, tuple[dict[str, Any], str | None]] = {}
    if not topics:
        return out
    wanted = set(topics)
    for m in rec.messages(topics):
        if m.topic in out:
            continue
        try:
            out[m.topic] = (_details(m.msgtype, m.msg, f"{rec.path}: {m.topic}"), None)
        except RecordingError as exc:
            out[m.topic] = ({}, str(exc))
        if len(out) == len(wanted):
            break
    return out


def _size_changes(rec: Recording, infos: Mapping[str, Any], topics: list[str]) -> dict[str, str]:
    """Image topics whose size changes, from ``SIZE_SAMPLES`` messages each (first, last, evenly between)."""
    picks = {n: {int(round(i)) for i in np.linspace(0, infos[n].count - 1, min(SIZE_SAMPLES, infos[n].count))} for n in topics
             if infos[n].count > 1}
    at: dict[str, int] = {}

    def keep(topic: str, index: int) -> bool:
        at[topic] = index
        return index in picks[topic]

    seen: dict[str, list[tuple[int, tuple[int, int]]]] = {n: [] for n in picks}
    for m in rec.messages(sorted(picks), keep):
        if m.msgtype == IMAGE:
            size: tuple[int, int] | None = (int(m.msg.width), int(m.msg.height))  # type: ignore[attr-defined]
        else:
            size = encoded_size(bytes(getattr(m.msg, "data", b"")))
        if size is not None:
            seen[m.topic].append((at[m.topic], size))
    out = {}
    for name, got in seen.items():
        changed = [(i, s) for i, s in got if s != got[0][1]]
        if changed:
            (_, (w0, h0)), (i1, (w1, h1)) = got[0], changed[0]
            last = max(i for i, s in got if s == got[0][1] and i < i1)
            out[name] = (f"image size changes from {w0}x{h0} (message {last} and before) to {w1}x{h1} (message {i1}), "
                         f"of {len(got)} messages sampled; ingest fails at the first frame that uses a changed image")
    return out


def _details(msgtype: str, msg: object, where: str) -> dict[str, Any]:
    d: dict[str, Any] = {}
    header = getattr(msg, "header", None)
    frame = getattr(header, "frame_id", None) if header is not None else None
    if frame:
        d["frame_id"] = str(frame)
    if msgtype == IMAGE:
        d.update(width=int(msg.width), height=int(msg.height), encoding=str(msg.encoding))  # type: ignore[attr-defined]
        decode_image(msg, where)  # refuses encodings the converter cannot read
    elif msgtype == COMPRESSED and is_compressed_image(msg):
        image = decode_image(msg, where)
        d.update(width=int(image.shape[1]), height=int(image.shape[0]), format=str(msg.format))  # type: ignore[attr-defined]
    elif msgtype == JOINT_STATE:
        d["names"] = [str(n) for n in field_value(msg, "name", where)]  # type: ignore[union-attr]
    elif msgtype == CAMERA_INFO:
        d.update(width=int(msg.width), height=int(msg.height), distortion_model=str(msg.distortion_model))  # type: ignore[attr-defined]
    elif msgtype == FRANKA_STATE:
        d["joints"] = int(np.asarray(field_value(msg, "q", where)).size)
    return d


def _topic_report(
    name: str,
    msgtype: str,
    logs: list[int],
    stamps: list[int | None],
    start_ns: int | None,
    details: dict[str, Any],
    problem: str | None,
) -> TopicReport:
    count = len(logs)
    if count == 0:
        return TopicReport(name, msgtype, 0, details=details, problem=problem)
    log = np.asarray(logs, dtype=np.int64)
    notes: list[str] = []
    have_header = bool(stamps) and len(stamps) == count and all(s is not None for s in stamps)
    if have_header:
        hdr = np.asarray(stamps, dtype=np.int64)
        if np.any(hdr == 0):
            notes.append(f"{int(np.count_nonzero(hdr == 0))} of {count} header stamps are zero (unset); measured on log time")
            have_header = False
    base = "header" if have_header else "log"
    times = hdr if have_header else log
    order = np.argsort(times, kind="stable")
    t_sorted, log_sorted = times[order], log[order]
    offset_median = offset_p99 = None
    if have_header:
        offsets = (log - hdr) / 1e9
        offset_median = float(np.median(offsets))
        offset_p99 = float(np.percentile(offsets, 99))
        if abs(offset_median) > CLOCK_MISMATCH_S:
            notes.append(f"header stamps are {offset_median:.6g} s from the log time: another clock")
        elif np.any(offsets < 0):
            notes.append(f"{int(np.count_nonzero(offsets < 0))} messages were logged before their header stamp (clocks not in sync?)")
        late = int(np.count_nonzero(hdr[1:] < np.maximum.accumulate(hdr)[:-1])) if count > 1 else 0
        if late:
            notes.append(f"{late} messages are stamped before one logged earlier (out of order; ingest sorts them by stamp)")
        jumps = clock_jumps(hdr, log, int(CLOCK_JUMP_S * 1e9))
        if jumps:
            origin = start_ns if start_ns is not None else int(log.min())
            shown = ", ".join(f"{j.step_ns / 1e9:+.3f} s at {(j.log_ns - origin) / 1e9:.3f} s (message {j.index})" for j in jumps[:5])
            notes.append(f"the header clock steps against the log clock by {shown}"
                         f"{f' ... ({len(jumps)} in all)' if len(jumps) > 5 else ''}: a clock jump (ingest fails unless stamp: log)")
    median_dt = p99_dt = rate = None
    gaps: list[Gap] = []
    gap_count = 0
    if count >= 2:
        dt = np.diff(t_sorted)
        positive = dt[dt > 0]
        med = float(np.median(dt)) if np.median(dt) > 0 else (float(np.median(positive)) if positive.size else 0.0)
        if med > 0:
            median_dt = med / 1e9
            rate = 1e9 / med
            p99_dt = float(np.percentile(dt, 99)) / 1e9
            big = np.flatnonzero(dt > GAP_FACTOR * med)
            gap_count = int(big.size)
            origin = start_ns if start_ns is not None else int(log.min())
            gaps = [Gap((int(log_sorted[i]) - origin) / 1e9, float(dt[i]) / 1e9) for i in big[:MAX_GAPS]]
        if np.any(dt == 0):
            notes.append(f"{int(np.count_nonzero(dt == 0))} messages share a {base} time with the previous one")
    duration = float(t_sorted[-1] - t_sorted[0]) / 1e9
    mean_rate = (count - 1) / duration if count >= 2 and duration > 0 else None
    return TopicReport(
        name=name,
        msgtype=msgtype,
        count=count,
        time_base=base,
        rate_hz=rate,
        mean_rate_hz=mean_rate,
        median_dt_s=median_dt,
        p99_dt_s=p99_dt,
        duration_s=duration,
        offset_median_s=offset_median,
        offset_p99_s=offset_p99,
        gap_count=gap_count,
        gaps=tuple(gaps),
        details=details,
        problem=problem,
        notes=tuple(notes),
    )


# --------------------------------------------------------------------------- the table


def _fmt(value: float | None, digits: int = 1, scale: float = 1.0) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    v = value * scale
    return f"{v:.{digits}f}" if abs(v) < 1e6 else f"{v:.3g}"


def _utc(ns: int | None) -> str:
    if ns is None:
        return "-"
    return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"


def _info(t: TopicReport) -> str:
    d = t.details
    if "width" in d and ("encoding" in d or "format" in d):
        return f"{d['width']}x{d['height']} {d.get('encoding') or d.get('format')}"
    if "names" in d:
        names = d["names"]
        shown = ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
        return f"{len(names)} joints: {shown}"
    if "distortion_model" in d:
        return f"{d['width']}x{d['height']} {d['distortion_model']}"
    if "joints" in d:
        return f"q: {d['joints']} joints"
    return ""


def format_report(report: InspectReport) -> str:
    """A readable table of the report: one row per topic, then gaps, problems and notes."""
    dur = report.duration_s
    lines = [
        f"{report.path}  ({report.kind}, {len(report.topics)} topics, {report.message_count} messages, "
        f"{_fmt(dur, 3)} s)",
        f"  from {_utc(report.start_ns)} to {_utc(report.end_ns)} (log time)",
    ]
    if report.metadata:
        lines.append("  metadata: " + ", ".join(f"{k}={v}" for k, v in sorted(report.metadata.items())))
    header = ["topic", "type", "count", "rate Hz", "mean Hz", "dt p99 ms", "span s", "time", "latency ms med/p99", "gaps", "sample"]
    rows = []
    for t in report.topics:
        if t.offset_median_s is None:
            latency = "-"
        elif abs(t.offset_median_s) > CLOCK_MISMATCH_S:
            latency = "other clock"
        else:
            latency = f"{_fmt(t.offset_median_s, 1, 1e3)}/{_fmt(t.offset_p99_s, 1, 1e3)}"
        rows.append([
            t.name, t.msgtype or "?", str(t.count), _fmt(t.rate_hz, 2), _fmt(t.mean_rate_hz, 2), _fmt(t.p99_dt_s, 1, 1e3),
            _fmt(t.duration_s, 2), t.time_base or "-", latency, str(t.gap_count), _info(t) if not t.problem else "UNREADABLE",
        ])
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    right = {2, 3, 4, 5, 6, 8, 9}

    def line(cells: list[str]) -> str:
        return "  ".join(c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    lines += ["", line(header), line(["-" * w for w in widths])]
    lines += [line(r) for r in rows]
    gapped = [t for t in report.topics if t.gap_count]
    if gapped:
        lines += ["", f"Gaps (inter-arrival > {GAP_FACTOR:g} x median), at log time from the start:"]
        for t in gapped:
            shown = ", ".join(f"{g.length_s * 1e3:.0f} ms after {g.after_s:.3f} s" for g in t.gaps[:8])
            more = f", ... ({t.gap_count} in all)" if t.gap_count > 8 else ""
            lines.append(f"  {t.name}: {shown}{more}")
    problems = [t for t in report.topics if t.problem]
    if problems:
        lines += ["", "Unreadable topics:"]
        lines += [f"  {t.name}: {t.problem}" for t in problems]
    topic_notes = [(t.name, n) for t in report.topics for n in t.notes]
    if topic_notes or report.notes:
        lines += ["", "Notes:"]
        lines += [f"  {name}: {n}" for name, n in topic_notes]
        lines += [f"  {n}" for n in report.notes]
    return "\n".join(lines) + "\n"

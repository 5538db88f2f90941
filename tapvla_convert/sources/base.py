"""The one small protocol every recording reader implements, and what the readers share.

A :class:`Recording` lists its topics (:class:`TopicInfo`), its time range and metadata,
and iterates :class:`Message` records in log-time order for the topics asked for, decoding
only those. Type names are always in ROS 2 spelling (``sensor_msgs/msg/Image``), times are
int64 nanoseconds: ``log_ns`` is when the recorder received a message, ``stamp_ns`` its
``header.stamp`` (``None`` for messages without a header).

The type-store helpers here build the rosbags type stores the readers fall back on: the
stock store of a ROS distribution, the ``.msg`` folders a rig config names (``msg_paths``)
and the definitions shipped in :mod:`tapvla_convert.msgs`.
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Callable, NamedTuple, Protocol, Self, runtime_checkable

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.msg import normalize_msgtype
from rosbags.typesys.store import Typestore

from tapvla_convert.errors import RecordingError
from tapvla_convert.msgs import register_custom_types

#: Topic that carries the recording's metadata as JSON (std_msgs/String), in every format.
METADATA_TOPIC = "/tapvla/metadata"
#: Name of the MCAP metadata record that carries it too.
METADATA_RECORD = "tapvla"
HEADER_TYPE = "std_msgs/msg/Header"


#: ``keep(topic, index)``: whether to decode the ``index``-th message (0-based, log order) of ``topic``.
Keep = Callable[[str, int], bool]


class TopicInfo(NamedTuple):
    """One topic: its type (ROS 2 spelling), message count and first / last log time (``None`` when empty)."""

    name: str
    msgtype: str
    count: int
    first_log_ns: int | None
    last_log_ns: int | None


class Message(NamedTuple):
    """One decoded message. ``stamp_ns`` is ``header.stamp`` if the message has a header, else ``None``."""

    topic: str
    msgtype: str
    stamp_ns: int | None
    log_ns: int
    msg: object


class Stamp(NamedTuple):
    """The times of one message without its content (see :meth:`Recording.stamps`).

    From :meth:`Recording.scan`, ``load()`` decodes the message later if wanted (it keeps the
    message's bytes alive while the Stamp is held)."""

    topic: str
    stamp_ns: int | None
    log_ns: int
    load: Callable[[], Message] | None = None


@runtime_checkable
class Recording(Protocol):
    """An open recording. Use it as a context manager, or call :meth:`close`."""

    path: Path
    #: What kind of container it is, in words (``"MCAP"``, ``"ROS 1 bag"``, ``"rosbag2 (sqlite3)"``).
    kind: str
    #: Things the reader worked around, for the user to know (e.g. a stored definition that did not fit).
    notes: list[str]
    #: ``None`` for a whole file; for a damaged one read up to its damage (a crashed recorder), what
    #: was recovered and what is lost, in words (a warning; ``open_recording(strict=True)`` refuses it).
    damage: str | None

    def topics(self) -> dict[str, TopicInfo]: ...

    @property
    def start_ns(self) -> int | None: ...

    @property
    def end_ns(self) -> int | None: ...

    def metadata(self) -> dict[str, str]: ...

    def messages(self, topics: Iterable[str], keep: Keep | None = None) -> Iterator[Message]: ...

    def stamps(self, topics: Iterable[str], *, header: bool = True) -> Iterator[Stamp]: ...

    def scan(self, decode: Iterable[str], stamp_only: Iterable[str]) -> Iterator[Message | Stamp]: ...

    def close(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None: ...


class RecordingBase:
    """Shared behaviour: context manager, topic checks, metadata from the metadata topic."""

    path: Path
    kind: str
    notes: list[str]
    damage: str | None = None

    def topics(self) -> dict[str, TopicInfo]:  # pragma: no cover - implemented by the readers
        raise NotImplementedError

    def messages(self, topics: Iterable[str], keep: Keep | None = None) -> Iterator[Message]:  # pragma: no cover
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.path}>"

    def _wanted(self, topics: Iterable[str]) -> list[str]:
        """The requested topics, checked against the recording (a ``str`` is one topic, not letters)."""
        wanted = [topics] if isinstance(topics, str) else list(dict.fromkeys(topics))
        known = self.topics()
        missing = [t for t in wanted if t not in known]
        if missing:
            names = ", ".join(sorted(known)) or "none"
            raise RecordingError(
                f"{self.path}: no topic {', '.join(map(repr, missing))} in this recording (its topics: {names})"
            )
        return wanted

    def _metadata_from_topic(self) -> dict[str, str]:
        if METADATA_TOPIC not in self.topics():
            return {}
        for message in self.messages([METADATA_TOPIC]):
            return parse_metadata_json(getattr(message.msg, "data", None), f"{self.path}: {METADATA_TOPIC}")
        return {}


def recovery_text(file: object, what: str, messages: int, seconds: float, good_until: int, size: int,
                  cut_chunk: tuple[int, int, int] | None, stopped: str | None, lost: str = "the rest is lost") -> str:
    """The warning of a damaged recording read up to the damage: what was wrong, how much was recovered."""
    share = (1000 * good_until // size) / 10 if size else 0.0  # rounded down: 99.96 % is not 100
    text = (f"{file}: {what}; recovered {messages} messages / {seconds:.1f} s up to byte {good_until:,} "
            f"of {size:,} ({share:.1f} %); {lost}")
    if cut_chunk is not None:
        at, declared, present = cut_chunk
        text += (f" (the last chunk, at byte {at:,}, is cut: {present:,} of its {declared:,} bytes; a chunk is "
                 "compressed, so it is lost whole)")
    elif stopped:
        text += f" ({stopped})"
    return text


def parse_metadata_json(text: object, where: str) -> dict[str, str]:
    """The metadata dict carried as JSON text (values that are not strings are written as JSON)."""
    if not isinstance(text, str):
        raise RecordingError(f"{where}: expected a std_msgs/String with JSON text, got {type(text).__name__}")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordingError(f"{where}: metadata is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise RecordingError(f"{where}: metadata must be a JSON object of strings, got {type(data).__name__}")
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True) for k, v in data.items()}


# --------------------------------------------------------------------------- merging


class MergedRecording(RecordingBase):
    """Several recordings read as one (the files of a split rosbag2 folder), merged by log time."""

    def __init__(self, path: Path, parts: Sequence[Recording], kind: str) -> None:
        self.path = path
        self.kind = kind
        self.parts = list(parts)
        self.notes = [note for part in self.parts for note in part.notes]
        self.damage = "; ".join(p.damage for p in self.parts if p.damage) or None
        self._topics: dict[str, TopicInfo] | None = None

    def topics(self) -> dict[str, TopicInfo]:
        if self._topics is None:
            merged: dict[str, TopicInfo] = {}
            for part in self.parts:
                for name, info in part.topics().items():
                    have = merged.get(name)
                    merged[name] = info if have is None else merge_topic_info(have, info)
            self._topics = dict(sorted(merged.items()))
        return self._topics

    @property
    def start_ns(self) -> int | None:
        return _min_or_none(part.start_ns for part in self.parts)

    @property
    def end_ns(self) -> int | None:
        return _max_or_none(part.end_ns for part in self.parts)

    def metadata(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for part in self.parts:
            out.update(part.metadata())
        return out

    def messages(self, topics: Iterable[str], keep: Keep | None = None) -> Iterator[Message]:
        wanted = self._wanted(topics)
        streams = []
        offset: dict[str, int] = {}
        for p in self.parts:  # split files follow each other in time: a topic's index runs on across them
            mine = [t for t in wanted if t in p.topics()]
            part_keep = None if keep is None else (lambda t, i, off=dict(offset): keep(t, off.get(t, 0) + i))
            streams.append(p.messages(mine, part_keep))
            for t in mine:
                offset[t] = offset.get(t, 0) + p.topics()[t].count
        return heapq.merge(*streams, key=lambda m: m.log_ns)

    def stamps(self, topics: Iterable[str], *, header: bool = True) -> Iterator[Stamp]:
        wanted = self._wanted(topics)
        streams = [p.stamps([t for t in wanted if t in p.topics()], header=header) for p in self.parts]
        return heapq.merge(*streams, key=lambda s: s.log_ns)

    def scan(self, decode: Iterable[str], stamp_only: Iterable[str]) -> Iterator[Message | Stamp]:
        dec, only = self._wanted(decode), self._wanted(stamp_only)
        streams = [p.scan([t for t in dec if t in p.topics()], [t for t in only if t in p.topics()]) for p in self.parts]
        return heapq.merge(*streams, key=lambda m: m.log_ns)

    def close(self) -> None:
        for part in self.parts:
            part.close()


def merge_topic_info(a: TopicInfo, b: TopicInfo) -> TopicInfo:
    """One topic seen in two places (files, connections): counts add up, times span both."""
    return TopicInfo(
        a.name,
        a.msgtype if a.msgtype == b.msgtype or not b.msgtype else (a.msgtype or b.msgtype),
        a.count + b.count,
        _min_or_none((a.first_log_ns, b.first_log_ns)),
        _max_or_none((a.last_log_ns, b.last_log_ns)),
    )


def _min_or_none(values: Iterable[int | None]) -> int | None:
    present = [v for v in values if v is not None]
    return min(present) if present else None


def _max_or_none(values: Iterable[int | None]) -> int | None:
    present = [v for v in values if v is not None]
    return max(present) if present else None


# --------------------------------------------------------------------------- type stores


def ros2_name(msgtype: str) -> str:
    """``pkg/Type`` (ROS 1, or a loose MCAP schema name) -> ``pkg/msg/Type``."""
    return normalize_msgtype(msgtype.strip())


def msg_texts(msg_paths: Sequence[Path]) -> dict[str, str]:
    """``.msg`` definitions under the given folders, by ROS 2 type name.

    Each folder holds packages (``<folder>/<pkg>/msg/<Type>.msg``) or is one package itself
    (``<folder>/msg/<Type>.msg``, the package named after the folder). Earlier folders win.
    """
    texts: dict[str, str] = {}
    for folder in msg_paths:
        folder = Path(folder)
        if not folder.is_dir():
            raise RecordingError(f"msg_paths folder {folder} not found; it should hold <package>/msg/<Type>.msg files")
        files = sorted(folder.glob("*/msg/*.msg")) + sorted(folder.glob("msg/*.msg"))
        for path in files:
            name = f"{path.parent.parent.name}/msg/{path.stem}"
            if name not in texts:
                try:
                    texts[name] = path.read_text(encoding="utf-8")
                except (OSError, UnicodeDecodeError) as exc:
                    raise RecordingError(f"cannot read message definition {path}: {exc}") from None
    return texts


def types_from_texts(texts: Mapping[str, str]) -> dict[str, tuple[object, object]]:
    """rosbags parse trees of ``.msg`` texts (by type name); a bad file is a RecordingError naming it."""
    types: dict[str, tuple[object, object]] = {}
    for name, text in texts.items():
        try:
            types.update(get_types_from_msg(text, name))
        except Exception as exc:  # rosbags raises several parser error types
            raise RecordingError(f"message definition {name} cannot be parsed: {exc}") from None
    return types


def stock_store(ros1: bool) -> Typestore:
    """A fresh stock type store: ROS 1 Noetic for ROS 1 bags, ROS 2 Humble otherwise."""
    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def fallback_store(ros1: bool, msg_paths: Sequence[Path] = ()) -> Typestore:
    """Definitions for types a recording does not carry: stock, then ``msg_paths``, then the shipped ones.

    A stock type is never replaced (rosbags cannot), so ``msg_paths`` add types the stock store
    lacks and take precedence over the shipped :mod:`tapvla_convert.msgs` definitions.
    """
    store = stock_store(ros1)
    extra = {k: v for k, v in types_from_texts(msg_texts(msg_paths)).items() if k not in store.fielddefs}
    if extra:
        register(store, extra, "msg_paths")
    return register_custom_types(store)


def register(store: Typestore, types: Mapping[str, tuple[object, object]], origin: str) -> None:
    try:
        store.register(dict(types))
    except Exception as exc:
        raise RecordingError(f"message definitions from {origin} cannot be used: {exc}") from None


def complete_store(store: Typestore, source: Typestore) -> list[str]:
    """Add to ``store`` the types its definitions refer to but lack, taken from ``source``.

    Returns the names still missing (neither store has them).
    """
    missing: set[str] = set()
    while True:
        needed = {name for name in referenced_types(store) if name not in store.fielddefs}
        take = {name: source.fielddefs[name] for name in needed if name in source.fielddefs}
        missing = needed - take.keys()
        if not take:
            return sorted(missing)
        store.register(take)


def referenced_types(store: Typestore) -> set[str]:
    """Every complex type named by a field of a type in ``store``."""
    names: set[str] = set()

    def walk(desc: tuple) -> None:
        kind, rest = desc
        if kind == Nodetype.NAME:
            names.add(rest)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            walk(rest[0])

    for _, fields in store.fielddefs.values():
        for _, desc in fields:
            walk(desc)
    return names


def first_field_is_header(store: Typestore, msgtype: str) -> bool | None:
    """``True`` if the type's first field is a std_msgs/Header, ``None`` if it has a header elsewhere, else ``False``."""
    fields = store.fielddefs[msgtype][1]
    if not fields:
        return False
    name, desc = fields[0]
    if name == "header" and desc == (Nodetype.NAME, HEADER_TYPE):
        return True
    if any(n == "header" for n, _ in fields):
        return None
    return False


def header_stamp_cdr(data: bytes | memoryview) -> int | None:
    """``header.stamp`` read straight from a CDR message whose first field is a Header (no decoding)."""
    raw = bytes(data[:12])
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        return None
    order = "little" if raw[1] else "big"
    sec = int.from_bytes(raw[4:8], order, signed=True)
    nanosec = int.from_bytes(raw[8:12], order, signed=False)
    return sec * 1_000_000_000 + nanosec


def header_stamp_ros1(data: bytes | memoryview) -> int | None:
    """``header.stamp`` read straight from a ROS 1 message whose first field is a Header (seq, secs, nsecs)."""
    raw = bytes(data[:12])
    if len(raw) < 12:
        return None
    secs = int.from_bytes(raw[4:8], "little", signed=False)
    nsecs = int.from_bytes(raw[8:12], "little", signed=False)
    return secs * 1_000_000_000 + nsecs

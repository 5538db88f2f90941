"""Write synthetic recordings the way the real ROS tools write them.

* ``mcap``: one ROS 2 Humble MCAP file laid out like ``ros2 bag record -s mcap``
  (profile ``ros2``, ``ros2msg`` schemas with the concatenated ``.msg`` text, ``cdr``
  messages, ``offered_qos_profiles`` channel metadata, zstd chunks, summary and indexes).
* ``bag``: a ROS 1 Noetic bag v2.0 like ``rosbag record`` (connections with md5sum,
  message_definition, callerid and latching).

:mod:`.messages` builds the typed message objects for one format's typestore. Files are written
under a temporary name and renamed on close, and the same calls give the same bytes.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import IO, Literal, Protocol, Self

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.msg import normalize_msgtype
from rosbags.typesys.store import Typestore

from tapvla_convert import __version__
from tapvla_convert.errors import RecordingError
from tapvla_convert.msgs import register_custom_types

Format = Literal["mcap", "bag"]

#: Topic that carries the ``metadata`` dict as JSON in every format (a ROS 1 bag has no other place).
METADATA_TOPIC = "/tapvla/metadata"
#: Name of the MCAP metadata record that also carries it.
METADATA_RECORD = "tapvla"
#: Topics a real recorder sees from latched / transient-local publishers.
LATCHED_TOPICS = frozenset({"/tf_static", METADATA_TOPIC})

_FORMATS: tuple[Format, ...] = ("mcap", "bag")
_STORES: dict[Format, Stores] = {"mcap": Stores.ROS2_HUMBLE, "bag": Stores.ROS1_NOETIC}
# ros2 bag record's mcap plugin uses libmcap's default chunk size (768 KiB).
_MCAP_CHUNK_SIZE = 768 * 1024
_MCAP_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_BAG_COMPRESSION = {"lz4": Bag1Writer.CompressionFormat.LZ4, "bz2": Bag1Writer.CompressionFormat.BZ2}
_MCAP_LIBRARY = f"tapvla-convert {__version__} synth (rosbag2 humble layout); {LIBRARY_IDENTIFIER}"
_BAG_CALLERID = "/tapvla_synth"

# rmw enum values as rosbag2 Humble writes them (integers, not names).
_RELIABLE, _TRANSIENT_LOCAL, _VOLATILE = 1, 1, 2
_HISTORY_UNKNOWN, _LIVELINESS_AUTOMATIC = 3, 1
# RMW_DURATION_INFINITE (INT64_MAX ns) split into sec/nsec, as Humble prints it.
_INFINITE_SEC, _INFINITE_NSEC = 9223372036, 854775807


# --------------------------------------------------------------------------- typestores


@cache
def typestore_for(fmt: Format) -> Typestore:
    """The rosbags typestore of one format (Humble or Noetic) with the project's custom types."""
    _check_format(fmt)
    return register_custom_types(get_typestore(_STORES[fmt]))


def _check_format(fmt: str) -> None:
    if fmt not in _FORMATS:
        raise RecordingError(f"unknown recording format {fmt!r}; use one of {', '.join(_FORMATS)}")


def msgtype_of(msg: object) -> str:
    """The normalised type name (``sensor_msgs/msg/Image``) of a rosbags message object."""
    name = getattr(msg, "__msgtype__", None)
    if not isinstance(name, str):
        raise RecordingError(f"{type(msg).__name__} is not a rosbags message object (no __msgtype__)")
    return name


def qos_profiles_yaml(topic: str) -> str:
    """``offered_qos_profiles`` text as rosbag2 Humble stores it for one publisher of ``topic``.

    Durability is transient_local for latched topics (``/tf_static``), else volatile.
    """
    durability = _TRANSIENT_LOCAL if topic in LATCHED_TOPICS else _VOLATILE
    infinite = f"    sec: {_INFINITE_SEC}\n    nsec: {_INFINITE_NSEC}"
    # yaml-cpp's block style, no trailing newline, like rosbag2's serializer.
    return (
        f"- history: {_HISTORY_UNKNOWN}\n"
        "  depth: 0\n"
        f"  reliability: {_RELIABLE}\n"
        f"  durability: {durability}\n"
        f"  deadline:\n{infinite}\n"
        f"  lifespan:\n{infinite}\n"
        f"  liveliness: {_LIVELINESS_AUTOMATIC}\n"
        f"  liveliness_lease_duration:\n{infinite}\n"
        "  avoid_ros_namespace_conventions: false"
    )


# --------------------------------------------------------------------------- writers


class RecordingWriter(Protocol):
    """An open recording: ``write`` in non-decreasing log time, then ``close`` (or use ``with``)."""

    path: Path

    def write(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None: ...

    def close(self) -> None: ...

    def abort(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None: ...


def open_recording(
    path: Path,
    fmt: Format,
    metadata: Mapping[str, str] | None = None,
    *,
    compression: str | None = None,
) -> RecordingWriter:
    """Start a recording at ``path`` (replaced atomically on close).

    ``metadata`` goes to the ``/tapvla/metadata`` topic (std_msgs/String, JSON) and, for
    MCAP, also to the ``tapvla`` metadata record. ``compression``: MCAP ``zstd`` (default),
    ``lz4`` or ``none``; bag ``none`` (default), ``lz4`` or ``bz2``.
    """
    _check_format(fmt)
    meta = _check_metadata(metadata)
    path = Path(path)
    if not path.parent.is_dir():
        raise RecordingError(f"cannot write recording {path}: folder {path.parent} does not exist")
    if fmt == "mcap":
        return _McapRecording(path, meta, compression or "zstd")
    return _BagRecording(path, meta, compression or "none")


def _check_metadata(metadata: Mapping[str, str] | None) -> dict[str, str] | None:
    if metadata is None:
        return None
    bad = [k for k, v in metadata.items() if not isinstance(k, str) or not isinstance(v, str)]
    if bad:
        raise RecordingError(f"recording metadata must map str to str; bad entries: {bad!r}")
    return dict(metadata)


def _temp_path(path: Path) -> Path:
    # Same folder so the rename is atomic; random part so concurrent writers never collide.
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.partial")


class _Recording:
    """Shared part: ordering checks, topic bookkeeping, metadata topic, atomic rename."""

    def __init__(self, path: Path, fmt: Format, metadata: dict[str, str] | None) -> None:
        self.path = path
        self.fmt: Format = fmt
        self.typestore = typestore_for(fmt)
        self._tmp = _temp_path(path)
        self._metadata = metadata
        self._metadata_pending = metadata is not None
        self._topic_types: dict[str, str] = {}
        self._last_log_ns = 0
        self._open = True

    # -- format specific hooks
    def _add_topic(self, topic: str, msgtype: str) -> None:
        raise NotImplementedError

    def _write_raw(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError

    def _discard(self) -> None:
        raise NotImplementedError

    # -- public API
    def write(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None:
        """Append one message; ``log_ns`` (receive time) must not go back in time."""
        if not self._open:
            raise RecordingError(f"recording {self.path} is already closed; cannot write {topic}")
        name = normalize_msgtype(msgtype)
        if msgtype_of(msg) != name:
            raise RecordingError(f"{topic}: message is a {msgtype_of(msg)}, but the type given is {msgtype}")
        if log_ns < 0:
            raise RecordingError(f"{topic}: log time {log_ns} ns is negative")
        if log_ns < self._last_log_ns:
            raise RecordingError(
                f"{topic}: log time {log_ns} ns is before the previous message ({self._last_log_ns} ns); "
                "write messages in non-decreasing log time"
            )
        if self._metadata_pending:
            # Logged with the first message, so it does not stretch the recording's time span.
            self._metadata_pending = False
            self.write(METADATA_TOPIC, "std_msgs/msg/String", self._metadata_msg(), log_ns)
        self._last_log_ns = log_ns
        known = self._topic_types.get(topic)
        if known is None:
            self._add_topic(topic, name)
            self._topic_types[topic] = name
        elif known != name:
            raise RecordingError(f"{topic}: already recorded as {known}, cannot also write {name}")
        try:
            self._write_raw(topic, name, msg, log_ns)
        except RecordingError:
            raise
        except Exception as exc:  # rosbags serialisers raise assorted errors on bad field values
            raise RecordingError(f"{topic}: cannot serialise {name} for {self.fmt}: {exc}") from exc

    def close(self) -> None:
        """Finish the file and move it to ``path``. Closing twice is harmless."""
        if not self._open:
            return
        if self._metadata_pending:
            self.write(METADATA_TOPIC, "std_msgs/msg/String", self._metadata_msg(), 0)
        self._open = False
        try:
            self._finish()
            os.replace(self._tmp, self.path)
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise

    def abort(self) -> None:
        """Drop the half-written file; ``path`` is left as it was."""
        if not self._open:
            return
        self._open = False
        try:
            self._discard()
        finally:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _metadata_msg(self) -> object:
        text = json.dumps(self._metadata, sort_keys=True, ensure_ascii=False)
        return self.typestore.types["std_msgs/msg/String"](data=text)


class _McapRecording(_Recording):
    """ROS 2 MCAP, laid out as rosbag2_storage_mcap writes it."""

    def __init__(self, path: Path, metadata: dict[str, str] | None, compression: str) -> None:
        if compression not in _MCAP_COMPRESSION:
            raise RecordingError(f"MCAP compression {compression!r} unknown; use one of {', '.join(_MCAP_COMPRESSION)}")
        super().__init__(path, "mcap", metadata)
        self._stream: IO[bytes] = self._tmp.open("xb")
        self._writer = McapWriter(
            self._stream, chunk_size=_MCAP_CHUNK_SIZE, compression=_MCAP_COMPRESSION[compression]
        )
        self._writer.start(profile="ros2", library=_MCAP_LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        if metadata is not None:
            self._writer.add_metadata(METADATA_RECORD, metadata)

    def _add_topic(self, topic: str, msgtype: str) -> None:
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            text, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            schema_id = self._writer.register_schema(msgtype, SchemaEncoding.ROS2, text.encode())
            self._schemas[msgtype] = schema_id
        self._channels[topic] = self._writer.register_channel(
            topic, MessageEncoding.CDR, schema_id, {"offered_qos_profiles": qos_profiles_yaml(topic)}
        )

    def _write_raw(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None:
        # Little endian pinned: the default follows the host, which would break determinism.
        data = bytes(self.typestore.serialize_cdr(msg, msgtype, little_endian=True))
        # rosbag2 stores the receive time as both log and publish time, sequence 0.
        self._writer.add_message(self._channels[topic], log_time=log_ns, data=data, publish_time=log_ns)

    def _finish(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._stream.close()

    def _discard(self) -> None:
        self._stream.close()


class _BagRecording(_Recording):
    """ROS 1 bag v2.0 through rosbags' writer (it stores no wall-clock time)."""

    def __init__(self, path: Path, metadata: dict[str, str] | None, compression: str) -> None:
        if compression != "none" and compression not in _BAG_COMPRESSION:
            raise RecordingError(f"bag compression {compression!r} unknown; use none, lz4 or bz2")
        super().__init__(path, "bag", metadata)
        self._writer = Bag1Writer(self._tmp)
        if compression != "none":
            self._writer.set_compression(_BAG_COMPRESSION[compression])
        self._writer.open()
        self._connections: dict[str, Connection] = {}
        self._seq: dict[str, int] = {}  # ROS 1 header seq per topic

    def _add_topic(self, topic: str, msgtype: str) -> None:
        # Given the typestore name, rosbags writes the ROS 1 name, md5sum and full definition.
        self._connections[topic] = self._writer.add_connection(
            topic,
            msgtype,
            typestore=self.typestore,
            callerid=_BAG_CALLERID,
            latching=1 if topic in LATCHED_TOPICS else 0,
        )

    def _write_raw(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None:
        header = getattr(msg, "header", None)
        if header is not None and hasattr(header, "seq"):
            # A ROS 1 publisher numbers its messages: seq counts up per topic from 0.
            header.seq = self._seq.get(topic, 0)
            self._seq[topic] = header.seq + 1
        self._writer.write(self._connections[topic], log_ns, self.typestore.serialize_ros1(msg, msgtype))

    def _finish(self) -> None:
        self._writer.close()

    def _discard(self) -> None:
        self._writer.abort()

"""ROS 1 bags, ROS 2 ``.db3`` files and rosbag2 folders, read with rosbags' :class:`AnyReader`.

Type definitions, per message type:

* the definition the file carries (ROS 1 bags always do; rosbag2 from Iron on, and MCAP
  storage) as rosbags' AnyReader registers it;
* for types the file does not define (rosbag2 sqlite3 before Iron stores none; an empty
  definition counts as none): the ``.msg`` files of the rig config's ``msg_paths``, the
  stock ROS 1 Noetic / ROS 2 Humble store, and the definitions shipped in
  :mod:`tapvla_convert.msgs` (franka_msgs/FrankaState);
* where a carried definition does not fit its messages (a wrong or truncated definition in
  the file), the stock definition is tried, and used if it fits; a note says so.

A ROS 1 bag without index (or with a damaged one) is read record by record by
:mod:`.bag_scan`, up to its damage; :attr:`damage` says what was recovered.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from functools import partial
from pathlib import Path

import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.rosbag1 import Reader as Reader1
from rosbags.typesys.store import Typestore

from tapvla_convert.errors import RecordingError
from tapvla_convert.sources.base import (
    Keep,
    Message,
    RecordingBase,
    Stamp,
    TopicInfo,
    fallback_store,
    first_field_is_header,
    header_stamp_cdr,
    header_stamp_ros1,
    merge_topic_info,
    recovery_text,
    ros2_name,
)
from tapvla_convert.sources.bag_scan import BagDamage, ChunkError, RecoveringReader, guard_chunks
from tapvla_convert.sources.decode import stamp_of

ROS1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"


class RosbagsRecording(RecordingBase):
    """A recording read through rosbags: ``files`` are one ``.bag``, or the ``.db3`` / ``.mcap`` files of one rosbag2."""

    def __init__(self, path: Path, files: Sequence[Path], kind: str, msg_paths: Sequence[Path] = ()) -> None:
        self.path = Path(path)
        self.kind = kind
        self.notes: list[str] = []
        self._files = [Path(f) for f in files]
        self._topics: dict[str, TopicInfo] | None = None
        self._chosen: dict[str, Typestore] = {}  # types whose stored definition did not fit: the store that does
        try:
            self._reader = AnyReader(self._files)
            self._ros1 = not self._reader.is2
            self._fallback = fallback_store(self._ros1, msg_paths)
            self._reader.default_typestore = self._fallback
            try:
                self._reader.open()
            except Exception as exc:  # noqa: BLE001 - a ROS 1 bag rosbags cannot open may still be read record by record
                if not self._ros1 or len(self._files) != 1:
                    raise
                self._recover(exc)
            for reader in self._reader.readers:
                if isinstance(reader, Reader1) and not isinstance(reader, RecoveringReader):
                    guard_chunks(reader, self._files[0].stat().st_size)
        except RecordingError:
            raise
        except (BagDamage, ChunkError) as exc:
            raise RecordingError(f"{self.path}: the {kind} is damaged: {exc}{self._topics_at(exc.offset)}") from None
        except KeyError as exc:
            if exc.args and exc.args[0] not in ("ros2msg", "ros2idl", "cdr"):
                raise RecordingError(
                    f"{self.path}: the {kind} stores message definitions with encoding {exc.args[0]!r} (rosbag2 writes "
                    "'unknown' when the message packages were not installed while recording), which rosbags cannot read; "
                    "re-record with the message packages sourced"
                ) from None
            raise RecordingError(f"{self.path}: cannot open the {kind}: {_explain(exc)}; expected {_expected(kind)}") from None
        except Exception as exc:  # AnyReaderError, ReaderError, TypesysError, OSError, sqlite errors ...
            raise RecordingError(f"{self.path}: cannot open the {kind}: {_explain(exc)}; expected {_expected(kind)}") from None
        for c in self._reader.connections:  # a damaged .db3 may hold anything in its topics table
            if not isinstance(c.topic, str) or not isinstance(c.msgtype, str) or not c.msgtype.strip():
                self.close()
                raise RecordingError(
                    f"{self.path}: connection {c.id} has topic {c.topic!r} and type {c.msgtype!r}, expected a topic "
                    f"name and a message type as text; the {kind} is damaged"
                )
        self._defined = {
            c.msgtype
            for c in self._reader.connections
            if c.msgdef.format != MessageDefinitionFormat.NONE and c.msgdef.data.strip()
        }

    def _recover(self, error: Exception) -> None:
        """Read the bag record by record (no index, or a damaged one); :attr:`damage` says what was recovered."""
        reader = RecoveringReader(self._files[0])
        self._reader = AnyReader(self._files, default_typestore=self._fallback)
        self._reader.readers = [reader]
        self._reader.open()
        n = sum(len(v) for v in reader.indexes.values())
        times = [x.time for v in reader.indexes.values() for x in v]
        seconds = (max(times) - min(times)) / 1e9 if times else 0.0
        what = ("no index (the recorder died before writing it; `rosbag reindex` would add it)" if not reader.indexed
                else f"its index cannot be read ({_explain(error)})")
        lost = "the rest is lost" if reader.stopped else "every chunk was read"
        self.damage = recovery_text(self.path, what, n, seconds, reader.good_until, reader.size, reader.cut_chunk,
                                    reader.stopped, lost)

    def _topics_at(self, offset: int) -> str:
        """``" (topics in it: ...)"`` for the chunk at ``offset`` of a ROS 1 bag, as its index tells."""
        readers = getattr(getattr(self, "_reader", None), "readers", [])
        for reader in readers:
            for info in getattr(reader, "chunk_infos", []):
                if info.pos == offset:
                    topics = sorted({c.topic for c in reader.connections if c.id in info.connection_counts})
                    return f" (topics in it: {', '.join(topics)})" if topics else ""
        return ""

    # ------------------------------------------------------------------ listing

    def topics(self) -> dict[str, TopicInfo]:
        if self._topics is None:
            times = self._connection_times()
            topics: dict[str, TopicInfo] = {}
            for conn in self._reader.connections:
                first, last = times.get(id(conn), (None, None))
                info = TopicInfo(conn.topic, ros2_name(conn.msgtype), conn.msgcount, first, last)
                have = topics.get(conn.topic)
                topics[conn.topic] = info if have is None else merge_topic_info(have, info)
            self._topics = dict(sorted(topics.items()))
        return self._topics

    def _connection_times(self) -> dict[int, tuple[int | None, int | None]]:
        """First / last log time per connection: from the bag's indexes, else one pass over the raw messages."""
        out: dict[int, tuple[int | None, int | None]] = {}
        pending = []
        for conn in self._reader.connections:
            owner = conn.owner
            indexes = getattr(owner, "indexes", None)  # rosbag1 Reader: per-connection sorted index entries
            entries = indexes.get(conn.id) if isinstance(indexes, dict) else None
            if entries is not None:
                out[id(conn)] = (entries[0].time, entries[-1].time) if entries else (None, None)
            elif conn.msgcount == 0:
                out[id(conn)] = (None, None)
            else:
                pending.append(conn)
        if pending:
            seen: dict[int, list[int]] = {}
            for conn, log_ns, _ in self._raw(pending):
                entry = seen.setdefault(id(conn), [log_ns, log_ns])
                entry[0] = min(entry[0], log_ns)
                entry[1] = max(entry[1], log_ns)
            for conn in pending:
                first_last = seen.get(id(conn))
                out[id(conn)] = (first_last[0], first_last[1]) if first_last else (None, None)
        return out

    @property
    def start_ns(self) -> int | None:
        return self._reader.start_time if self._reader.message_count else None

    @property
    def end_ns(self) -> int | None:
        # rosbags' end_time is one past the last message.
        return self._reader.end_time - 1 if self._reader.message_count else None

    def metadata(self) -> dict[str, str]:
        """The ``/tapvla/metadata`` topic's JSON (std_msgs/String), if the recording has one."""
        return self._metadata_from_topic()

    # ------------------------------------------------------------------ decoding

    def _connections(self, topics: list[str]) -> list[Connection]:
        wanted = set(topics)
        return [c for c in self._reader.connections if c.topic in wanted]

    def _raw(self, connections: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        if not connections:
            return
        try:
            for conn, log_ns, raw in self._reader.messages(connections=connections):
                if not isinstance(log_ns, int) or not isinstance(raw, (bytes, bytearray, memoryview)):
                    # a damaged .db3 may hold any SQLite value in its timestamp and data columns
                    raise RecordingError(
                        f"{self.path}: topic {conn.topic}: a message has time {log_ns!r:.40} and data of type "
                        f"{type(raw).__name__}; expected a time in integer ns and bytes; the {self.kind} is damaged"
                    )
                yield conn, log_ns, raw
        except RecordingError:
            raise
        except (BagDamage, ChunkError) as exc:
            raise RecordingError(f"{self.path}: the {self.kind} is damaged: {exc}{self._topics_at(exc.offset)}") from None
        except Exception as exc:
            raise RecordingError(f"{self.path}: cannot read the messages of the {self.kind}: {_explain(exc)}") from None

    def _store_for(self, conn: Connection) -> tuple[Typestore, str]:
        """The type store that decodes this connection's type, and where the definition came from."""
        if conn.msgtype in self._defined and conn.msgtype in self._reader.typestore.fielddefs:
            return self._reader.typestore, "file"
        if conn.msgtype in self._fallback.fielddefs:
            return self._fallback, "fallback"
        raise RecordingError(
            f"{self.path}: topic {conn.topic}: the recording carries no definition of {ros2_name(conn.msgtype)} "
            f"and none is known; give the folder that holds {_msg_file(conn.msgtype)} via the rig config's msg_paths"
        )

    def _deserialize(self, store: Typestore, raw: bytes, msgtype: str) -> object:
        if self._ros1:
            return store.deserialize_ros1(raw, msgtype)
        return store.deserialize_cdr(raw, msgtype)

    def _decode(self, conn: Connection, log_ns: int, raw: bytes) -> object:
        store = self._chosen.get(conn.msgtype)
        origin = "stock"
        if store is None:
            store, origin = self._store_for(conn)
        try:
            return self._deserialize(store, raw, conn.msgtype)
        except Exception as exc:
            where = f"{self.path}: topic {conn.topic}: message at log time {log_ns} ns"
            if store is not self._fallback and conn.msgtype in self._fallback.fielddefs:
                try:
                    msg = self._deserialize(self._fallback, raw, conn.msgtype)
                except Exception:
                    pass
                else:
                    self._chosen[conn.msgtype] = self._fallback
                    distro = "ROS 1 Noetic" if self._ros1 else "ROS 2 Humble"
                    self.notes.append(
                        f"{ros2_name(conn.msgtype)}: the definition stored in the file does not fit its messages "
                        f"({_explain(exc)}); decoded with the {distro} (or shipped) definition"
                    )
                    return msg
            raise RecordingError(
                f"{where} cannot be decoded as {ros2_name(conn.msgtype)} ({origin} definition): {_explain(exc)}"
            ) from None

    def _header_layout(self, conn: Connection) -> bool | None:
        store = self._chosen.get(conn.msgtype) or self._store_for(conn)[0]
        try:
            return first_field_is_header(store, conn.msgtype)
        except Exception:
            return None

    def messages(self, topics: Iterable[str], keep: Keep | None = None) -> Iterator[Message]:
        """Decoded messages of ``topics`` in log-time order (only those ``keep`` accepts); definitions are checked first."""
        conns = self._connections(self._wanted(topics))
        for conn in conns:
            self._store_for(conn)
        return self._messages(conns, keep)

    def _messages(self, conns: list[Connection], keep: Keep | None) -> Iterator[Message]:
        index: dict[str, int] = {}
        for conn, log_ns, raw in self._raw(conns):
            if keep is not None:
                i = index.get(conn.topic, 0)
                index[conn.topic] = i + 1
                if not keep(conn.topic, i):
                    continue
            msg = self._decode(conn, log_ns, raw)
            yield Message(conn.topic, ros2_name(conn.msgtype), stamp_of(msg), log_ns, msg)

    def stamps(self, topics: Iterable[str], *, header: bool = True) -> Iterator[Stamp]:
        """Header stamp and log time of each message of ``topics``, without decoding where the layout allows."""
        conns = self._connections(self._wanted(topics))
        layout = {id(c): self._header_layout(c) for c in conns} if header else {}
        return self._stamps(conns, layout, header)

    def scan(self, decode: Iterable[str], stamp_only: Iterable[str]) -> Iterator[Message | Stamp]:
        """One pass: decoded messages of ``decode`` and header stamps of ``stamp_only``, in log-time order."""
        dec = self._connections(self._wanted(decode))
        only = self._connections(self._wanted(stamp_only))
        for conn in dec:
            self._store_for(conn)
        layout = {id(c): self._header_layout(c) for c in only}
        return self._scan({id(c) for c in dec}, dec + only, layout)

    def _scan(self, dec: set[int], conns: list[Connection], layout: dict[int, bool | None]) -> Iterator[Message | Stamp]:
        read_header = header_stamp_ros1 if self._ros1 else header_stamp_cdr
        for conn, log_ns, raw in self._raw(conns):
            if id(conn) in dec:
                msg = self._decode(conn, log_ns, raw)
                yield Message(conn.topic, ros2_name(conn.msgtype), stamp_of(msg), log_ns, msg)
                continue
            kind = layout.get(id(conn), False)
            stamp = read_header(raw) if kind is True else stamp_of(self._decode(conn, log_ns, raw)) if kind is None else None
            yield Stamp(conn.topic, stamp, log_ns, partial(self._load, conn, log_ns, raw))

    def _load(self, conn: Connection, log_ns: int, raw: bytes) -> Message:
        msg = self._decode(conn, log_ns, raw)
        return Message(conn.topic, ros2_name(conn.msgtype), stamp_of(msg), log_ns, msg)

    def _stamps(self, conns: list[Connection], layout: dict[int, bool | None], header: bool) -> Iterator[Stamp]:
        read_header = header_stamp_ros1 if self._ros1 else header_stamp_cdr
        for conn, log_ns, raw in self._raw(conns):
            kind = layout.get(id(conn), False) if header else False
            if kind is True:
                stamp = read_header(raw)
            elif kind is None:
                stamp = stamp_of(self._decode(conn, log_ns, raw))
            else:
                stamp = None
            yield Stamp(conn.topic, stamp, log_ns)

    def close(self) -> None:
        try:
            if self._reader.stack is not None:
                self._reader.close()
        except Exception:
            pass


# --------------------------------------------------------------------------- rosbag2 folders


def rosbag2_files(folder: Path) -> tuple[list[Path], str, bool]:
    """The storage files of a rosbag2 folder, its storage id, and whether they are compressed."""
    meta_path = folder / "metadata.yaml"
    try:
        data = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
        info = data["rosbag2_bagfile_information"]
        storage = str(info.get("storage_identifier", ""))
        names = [str(p) for p in info.get("relative_file_paths", [])]
        compressed = bool(info.get("compression_mode")) and str(info.get("compression_mode")).lower() != "none"
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{meta_path}: cannot read the rosbag2 metadata: {exc}") from None
    except (yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
        raise RecordingError(
            f"{meta_path}: not rosbag2 metadata ({type(exc).__name__}: {exc}); expected a rosbag2_bagfile_information mapping"
        ) from None
    if storage not in ("sqlite3", "mcap"):
        raise RecordingError(f"{folder}: rosbag2 storage {storage!r} is not supported; expected sqlite3 or mcap")
    files = [folder / Path(name).name for name in names]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise RecordingError(f"{folder}: files named in metadata.yaml are missing: {', '.join(missing)}")
    if not files:
        raise RecordingError(f"{folder}: metadata.yaml lists no storage files (relative_file_paths)")
    return files, storage, compressed


# --------------------------------------------------------------------------- helpers


def _explain(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _expected(kind: str) -> str:
    if "ROS 1" in kind:
        return "a ROS 1 bag v2.0 (if the recording was cut short, run `rosbag reindex` on it first)"
    return "a rosbag2 recording (a folder with metadata.yaml and its .db3 / .mcap files, or one .db3 file)"


def _msg_file(msgtype: str) -> str:
    name = ros2_name(msgtype)
    pkg, _, leaf = name.partition("/msg/")
    return f"{pkg}/msg/{leaf}.msg"

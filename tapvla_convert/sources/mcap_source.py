"""ROS 2 MCAP files, read with ``mcap``'s records and decoded with rosbags' CDR deserialiser.

Decoding, per schema:

1. ``ros2msg`` and ``ros2idl`` schemas: the schema's own text is parsed by rosbags (field
   names with upper-case letters, such as franka_msgs/FrankaState's ``O_T_EE``, included),
   completed from the stock ROS 2 types where it leaves one out, and deserialised with it: the
   one CDR decoder of every container (ROS 1 bags and rosbag2 go through rosbags too), as fast
   as mcap-ros2-support or faster on each of the rig's message types (``bench/bench_decode.py``).
2. A channel whose schema is missing or empty is refused with a :class:`RecordingError`
   naming the topic and type, unless the rig config's ``msg_paths`` hold the type's ``.msg``
   file, which is then used.

Per-topic counts and first / last log times come from the summary's message indexes, so
listing topics does not decompress a single chunk; files without them are scanned once.
Records are read by :mod:`.mcap_scan` (every length checked against the file, chunks
decompressed with a bound); a file without footer or summary is read up to its damage. A read
of some topics decompresses only the chunks that hold one of them: each chunk's channels come
from its entry in the summary's chunk index (the channels it has message indexes for) or, for a
file read from its start, from the scan.

Why one module of ~550 lines: it is one container format's reader, and its paths (indexed,
scanned, damaged; decoders per schema encoding) share the reader's state; the record layer is
already apart in :mod:`.mcap_scan`.
"""

from __future__ import annotations

import io
import os
import struct
from array import array
from collections.abc import Callable, Iterable, Iterator, Sequence
from functools import partial
from pathlib import Path
from typing import BinaryIO, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Header, Message as McapMessage, MessageIndex, Metadata, Schema
from mcap.summary import Summary
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from tapvla_convert.errors import RecordingError
from tapvla_convert.sources.base import (
    METADATA_RECORD,
    Keep,
    Message,
    RecordingBase,
    Stamp,
    TopicInfo,
    complete_store,
    fallback_store,
    first_field_is_header,
    header_stamp_cdr,
    merge_topic_info,
    msg_texts,
    recovery_text,
    ros2_name,
    stock_store,
)
from tapvla_convert.sources.decode import stamp_of
from tapvla_convert.sources.mcap_scan import (
    BoundedFile,
    McapDamage,
    Scan,
    Span,
    SpanTable,
    merged,
    parse_record,
    read_at,
    records,
    scan_file,
    shared,
)
from tapvla_convert.sources.unpack import MAX_CHUNK_BYTES

MCAP_MAGIC = b"\x89MCAP0\r\n"
_IDL_SEPARATOR = "=" * 80 + "\n"


class _Decoder(NamedTuple):
    msgtype: str
    decode: Callable[[bytes], object]
    #: True: the first field is a std_msgs/Header (stamps are read without decoding); None: a
    #: header elsewhere (decode to find it); False: no header.
    header: bool | None


class McapRecording(RecordingBase):
    """One ``.mcap`` file. ``msg_paths``: folders of ``<pkg>/msg/<Type>.msg`` for types with empty schemas.

    A file without footer or summary (a crashed recorder) is read from its start up to the
    first record it does not hold whole; :attr:`damage` then says how much was recovered.
    """

    kind = "MCAP"

    def __init__(self, path: Path, msg_paths: Sequence[Path] = (), *, display_path: Path | None = None) -> None:
        self.path = Path(display_path or path)
        self.file = Path(path)
        self.notes: list[str] = []
        self.damage: str | None = None
        self._msg_paths = tuple(Path(p) for p in msg_paths)
        self._msg_texts: dict[str, str] | None = None
        self._decoders: dict[int, _Decoder] = {}
        self._by_schema: dict[int, _Decoder] = {}
        self._topics: dict[str, TopicInfo] | None = None
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        self._range: tuple[int | None, int | None] = (None, None)
        self._spans = SpanTable()
        self._found: Scan | None = None
        self.summary: Summary | None = None
        # (offset, length) of each chunk's message index records, from the summary's chunk index
        # (kept as two int arrays: the library's ChunkIndex objects cost ~700 bytes a chunk).
        self._index_blocks: tuple[array, array] | None = None
        try:
            self._stream = self.file.open("rb")
            self._size = os.fstat(self._stream.fileno()).st_size
        except OSError as exc:
            raise RecordingError(f"{self.file}: cannot open the MCAP file: {exc.strerror or exc}") from None
        try:
            self._open()
        except BaseException:
            self._stream.close()
            raise

    # ------------------------------------------------------------------ opening

    def _fail(self, what: str, exc: BaseException | None = None) -> RecordingError:
        if isinstance(exc, McapDamage):
            return RecordingError(f"{self.file}: {what}: {exc}; the file is damaged there")
        detail = f" ({type(exc).__name__}: {exc})" if exc is not None and str(exc) else (
            f" ({type(exc).__name__})" if exc is not None else ""
        )
        return RecordingError(
            f"{self.file}: {what}{detail}; expected a complete MCAP file (is it truncated, or still being recorded?)"
        )

    def _open(self) -> None:
        head = self._stream.read(len(MCAP_MAGIC) + 9)
        if head[: len(MCAP_MAGIC)] != MCAP_MAGIC:
            raise RecordingError(
                f"{self.file}: not an MCAP file (it does not start with the MCAP magic bytes); "
                "expected a ROS 2 MCAP recording"
            )
        try:
            offset, opcode, body = _first_record(self._stream, self._size)
            if opcode != Opcode.HEADER:
                raise McapDamage(offset, f"expected the MCAP header record, found opcode {opcode:#04x}")
            header = parse_record(body, offset, Header)
        except McapDamage as exc:
            raise self._fail("cannot read the MCAP header", exc) from None
        if header.profile not in ("ros2", ""):  # type: ignore[attr-defined]
            self.notes.append(f"MCAP profile is {header.profile!r}, not 'ros2'; only ROS 2 CDR channels can be decoded")  # type: ignore[attr-defined]
        footer = True
        try:
            self._stream.seek(0)  # the library reads the magic where the file stands
            self.summary = SeekingReader(BoundedFile(self._stream, self._size), decoder_factories=()).get_summary()
        except Exception:  # noqa: BLE001 - any failure of the library on these bytes means "no usable footer/summary"
            footer = False
        # Every chunk lists its message indexes: their channels and the index blocks can be used.
        listed = self.summary is not None and all(c.message_index_offsets for c in self.summary.chunk_indexes)
        spans = self._index_spans(listed) if self.summary is not None else None
        if spans is not None:
            assert self.summary is not None
            self._channels = dict(self.summary.channels)
            self._schemas = dict(self.summary.schemas)
            self._spans = spans
            chunks = self.summary.chunk_indexes
            if listed:
                self._index_blocks = (array("q", [c.chunk_start_offset + c.chunk_length for c in chunks]),
                                      array("q", [c.message_index_length for c in chunks]))
            chunks.clear()  # what is used of them is in the spans (their channels too) and the index blocks
            return
        self._scan_file()
        scan = self._found
        assert scan is not None
        if not footer and not scan.complete:
            self.damage = self._damage_text(scan, "no summary or footer (recorder crashed?)")
        elif scan.stopped:
            self.damage = self._damage_text(scan, "the file cannot be read to its end")
        elif not footer:
            self.notes.append("the file has no footer (its summary is cut off), but its data section is whole: every message was read")
        elif self.summary is not None and self.summary.chunk_indexes:
            self.notes.append("the summary's chunk index does not match the file; the file was read from its start")

    def _index_spans(self, listed: bool) -> SpanTable | None:
        """Spans from the summary's chunk indexes, if there are any and they fit the file.

        Each span's channels are those its chunk has message indexes for, when every chunk lists
        its message indexes (``listed``; a writer may leave them out: then no chunk's channels are
        known, and every read opens every chunk, as one without an index does).
        """
        s = self.summary
        if s is None or not s.chunk_indexes:
            return None
        sets: dict[frozenset[int], frozenset[int]] = {}
        spans = SpanTable()
        for c in s.chunk_indexes:
            end = c.chunk_start_offset + c.chunk_length
            if c.chunk_start_offset < len(MCAP_MAGIC) or end > self._size or c.chunk_length > MAX_CHUNK_BYTES + 4096:
                return None
            ids = shared(sets, c.message_index_offsets) if listed else None
            spans.append(Span(c.chunk_start_offset, end, c.message_start_time, c.message_end_time, True, ids))
        return spans

    def _scan_file(self) -> None:
        try:
            scan = scan_file(self._stream, self._size)
        except McapDamage as exc:
            raise self._fail("cannot read the MCAP records", exc) from None
        self._found = scan
        self._spans = scan.spans
        for k, v in scan.schemas.items():
            self._schemas.setdefault(k, v)
        for k, v in scan.channels.items():
            self._channels.setdefault(k, v)

    def _damage_text(self, scan: Scan, what: str) -> str:
        count = sum(v[0] for v in scan.times.values())
        firsts = [v[1] for v in scan.times.values()]
        lasts = [v[2] for v in scan.times.values()]
        seconds = (max(lasts) - min(firsts)) / 1e9 if firsts else 0.0
        return recovery_text(self.file, what, count, seconds, scan.good_until, self._size, scan.cut_chunk, scan.stopped)

    # ------------------------------------------------------------------ listing

    def topics(self) -> dict[str, TopicInfo]:
        if self._topics is None:
            per_channel = self._index_times() if self._found is None else None
            if per_channel is None:
                if self._found is None:
                    self._scan_file()
                assert self._found is not None
                per_channel = {cid: (v[0], v[1], v[2]) for cid, v in self._found.times.items()}
            topics: dict[str, TopicInfo] = {}
            for cid, channel in sorted(self._channels.items()):
                count, first, last = per_channel.get(cid, (0, None, None))
                info = TopicInfo(channel.topic, self._type_of(channel), count, first, last)
                have = topics.get(channel.topic)
                if have is not None:
                    info = merge_topic_info(have, info)
                topics[channel.topic] = info
            self._topics = dict(sorted(topics.items()))
            firsts = [i.first_log_ns for i in topics.values() if i.first_log_ns is not None]
            lasts = [i.last_log_ns for i in topics.values() if i.last_log_ns is not None]
            self._range = (min(firsts) if firsts else None, max(lasts) if lasts else None)
        return self._topics

    def _type_of(self, channel: Channel) -> str:
        schema = self._schemas.get(channel.schema_id)
        return ros2_name(schema.name) if schema is not None and schema.name else ""

    def _index_times(self) -> dict[int, tuple[int, int | None, int | None]] | None:
        """(count, first, last) log time per channel from the message index records after each chunk."""
        s = self.summary
        if s is None or self._index_blocks is None:
            return None
        out: dict[int, list] = {}
        try:
            for start, length in zip(*self._index_blocks):
                block = read_at(self._stream, self._size, start, length)
                for offset, opcode, body in records(block, start):
                    if opcode != Opcode.MESSAGE_INDEX:
                        continue
                    index = MessageIndex.read(ReadDataStream(io.BytesIO(bytes(body))))
                    if not index.records:
                        continue
                    times = [t for t, _ in index.records]
                    entry = out.setdefault(index.channel_id, [0, None, None])
                    entry[0] += len(times)
                    lo, hi = min(times), max(times)
                    entry[1] = lo if entry[1] is None else min(entry[1], lo)
                    entry[2] = hi if entry[2] is None else max(entry[2], hi)
        except Exception:  # noqa: BLE001 - a damaged index (any parse failure): read the messages themselves
            return None
        stats = s.statistics
        if stats is not None and stats.message_count != sum(v[0] for v in out.values()):
            return None
        return {cid: (v[0], v[1], v[2]) for cid, v in out.items()}

    @property
    def start_ns(self) -> int | None:
        stats = self.summary.statistics if self.summary is not None and self._found is None else None
        if stats is not None and stats.message_count:
            return stats.message_start_time
        self.topics()
        return self._range[0]

    @property
    def end_ns(self) -> int | None:
        stats = self.summary.statistics if self.summary is not None and self._found is None else None
        if stats is not None and stats.message_count:
            return stats.message_end_time
        self.topics()
        return self._range[1]

    def metadata_records(self) -> dict[str, dict[str, str]]:
        """Every MCAP metadata record, by name (``tapvla``, ``rosbag2``, ...)."""
        if self._found is not None:
            found = list(self._found.metadata)
        else:
            assert self.summary is not None
            found = []
            try:
                for index in self.summary.metadata_indexes:
                    data = read_at(self._stream, self._size, index.offset, index.length)
                    for offset, opcode, body in records(data, index.offset):
                        if opcode == Opcode.METADATA:
                            found.append(parse_record(body, offset, Metadata))
            except McapDamage as exc:
                raise self._fail("cannot read the MCAP metadata records", exc) from None
        return {r.name: dict(r.metadata) for r in found}  # type: ignore[attr-defined]

    def metadata(self) -> dict[str, str]:
        """The ``tapvla`` metadata record; without one, the ``/tapvla/metadata`` topic's JSON."""
        record = self.metadata_records().get(METADATA_RECORD)
        if record is not None:
            return dict(record)
        return self._metadata_from_topic()

    # ------------------------------------------------------------------ decoding

    def _channels_of(self, topics: list[str]) -> list[Channel]:
        self.topics()
        wanted = set(topics)
        return [c for _, c in sorted(self._channels.items()) if c.topic in wanted]

    def _decoder(self, channel: Channel) -> _Decoder:
        dec = self._decoders.get(channel.id)
        if dec is None:
            schema = self._schemas.get(channel.schema_id)
            key = channel.schema_id
            dec = self._by_schema.get(key) if schema is not None and channel.message_encoding == "cdr" else None
            if dec is None:
                dec = self._build_decoder(channel, schema)
                if schema is not None:
                    self._by_schema[key] = dec
            self._decoders[channel.id] = dec
        return dec

    def _build_decoder(self, channel: Channel, schema: Schema | None) -> _Decoder:
        where = f"{self.path}: topic {channel.topic}"
        if channel.message_encoding != "cdr":
            raise RecordingError(
                f"{where}: messages are encoded as {channel.message_encoding!r}; only ROS 2 CDR messages can be read"
            )
        name = ros2_name(schema.name) if schema is not None and schema.name else ""
        text = schema.data.decode("utf-8", errors="replace") if schema is not None else ""
        encoding = schema.encoding if schema is not None else ""
        if not text.strip() or encoding not in ("ros2msg", "ros2idl", "omgidl"):
            return self._decoder_from_msg_paths(where, name, encoding, text)
        return self._rosbags_decoder(where, name, text, idl=encoding != "ros2msg")

    def _rosbags_decoder(self, where: str, name: str, text: str, *, idl: bool) -> _Decoder:
        store = get_typestore(Stores.EMPTY)
        try:
            if idl:
                types: dict = {}
                if text.startswith(f"{_IDL_SEPARATOR}IDL: "):
                    for part in text.split(_IDL_SEPARATOR)[1:]:
                        _, body = part.split("\n", 1)
                        types.update(get_types_from_idl(body))
                else:
                    types.update(get_types_from_idl(text))
            else:
                types = get_types_from_msg(text, name)
            store.register(types)
        except Exception as exc:
            raise RecordingError(f"{where}: the message definition of {name} in the file cannot be parsed: {_first_line(exc)}") from None
        missing = complete_store(store, stock_store(False))
        if name not in store.fielddefs:
            raise RecordingError(f"{where}: the file's definition does not define {name}")
        if missing:
            raise RecordingError(
                f"{where}: the definition of {name} refers to {', '.join(missing)}, which the file does not define; "
                "give their .msg files via the rig config's msg_paths"
            )
        return _Decoder(name, _cdr(store, name), first_field_is_header(store, name))

    def _decoder_from_msg_paths(self, where: str, name: str, encoding: str, text: str) -> _Decoder:
        if self._msg_texts is None:
            self._msg_texts = msg_texts(self._msg_paths)
        what = "has no schema" if not name else (
            f"has an empty schema for {name}" if not text.strip() else f"has a {encoding!r} schema for {name}"
        )
        if not name or name not in self._msg_texts:
            pkg, _, leaf = name.partition("/msg/")
            expected = f"{pkg}/msg/{leaf}.msg" if name else "<pkg>/msg/<Type>.msg"
            searched = (
                f" (not found in msg_paths {', '.join(map(str, self._msg_paths))})" if self._msg_paths else ""
            )
            raise RecordingError(
                f"{where} {what}, so its messages cannot be decoded{searched}; give the folder that holds "
                f"{expected} via the rig config's msg_paths"
            )
        store = fallback_store(False, self._msg_paths)
        self.notes.append(f"{name}: the file has no definition; used {name}.msg from msg_paths")
        return _Decoder(name, _cdr(store, name), first_field_is_header(store, name))

    def _decode(self, channel: Channel, dec: _Decoder, message: McapMessage) -> object:
        data = bytes(message.data)  # a view into its chunk (mcap_scan.parse_message); the decoders want bytes
        try:
            return dec.decode(data)
        except Exception as exc:
            where = f"{self.path}: topic {channel.topic}: message at log time {message.log_time} ns"
            raise RecordingError(f"{where} cannot be decoded as {dec.msgtype}: {_first_line(exc)}") from None

    def _iter(self, topics: list[str]) -> Iterator[tuple[Channel, McapMessage]]:
        if not topics:
            return
        wanted = set(topics)
        ids = {cid for cid, c in self._channels.items() if c.topic in wanted}
        try:
            for _, message in merged(self._stream, self._size, self._spans, ids):
                channel = self._channels.get(message.channel_id)
                if channel is not None:
                    yield channel, message
        except McapDamage as exc:
            raise RecordingError(f"{self.file}: {exc}{self._topics_at(exc.offset)}; the file is damaged there") from None

    def _topics_at(self, offset: int) -> str:
        """``" (topics in it: ...)"`` for the chunk at ``offset``, as its span's channels tell."""
        for span in self._spans:
            if span.offset == offset and span.channels:
                names = sorted({self._channels[i].topic for i in span.channels if i in self._channels})
                return f" (topics in it: {', '.join(names)})" if names else ""
        return ""

    def messages(self, topics: Iterable[str], keep: Keep | None = None) -> Iterator[Message]:
        """Decoded messages of ``topics`` in log-time order (only those ``keep`` accepts); definitions are checked first."""
        wanted = self._wanted(topics)
        for channel in self._channels_of(wanted):
            self._decoder(channel)
        return self._messages(wanted, keep)

    def _messages(self, wanted: list[str], keep: Keep | None) -> Iterator[Message]:
        index: dict[str, int] = {}
        for channel, message in self._iter(wanted):
            if keep is not None:
                i = index.get(channel.topic, 0)
                index[channel.topic] = i + 1
                if not keep(channel.topic, i):
                    continue
            dec = self._decoder(channel)
            msg = self._decode(channel, dec, message)
            yield Message(channel.topic, dec.msgtype, stamp_of(msg), message.log_time, msg)

    def stamps(self, topics: Iterable[str], *, header: bool = True) -> Iterator[Stamp]:
        """Header stamp and log time of each message of ``topics``, without decoding where the layout allows."""
        wanted = self._wanted(topics)
        if header:
            for channel in self._channels_of(wanted):
                self._decoder(channel)
        return self._stamps(wanted, header)

    def scan(self, decode: Iterable[str], stamp_only: Iterable[str]) -> Iterator[Message | Stamp]:
        """One pass: decoded messages of ``decode`` and header stamps of ``stamp_only``, in log-time order."""
        dec = self._wanted(decode)
        only = self._wanted(stamp_only)
        for channel in self._channels_of(dec + only):
            self._decoder(channel)
        return self._scan(set(dec), dec + only)

    def _scan(self, dec: set[str], wanted: list[str]) -> Iterator[Message | Stamp]:
        for channel, message in self._iter(wanted):
            d = self._decoder(channel)
            if channel.topic in dec:
                msg = self._decode(channel, d, message)
                yield Message(channel.topic, d.msgtype, stamp_of(msg), message.log_time, msg)
            elif d.header is True:
                yield Stamp(channel.topic, header_stamp_cdr(message.data), message.log_time, partial(self._load, channel, message))
            else:
                stamp = stamp_of(self._decode(channel, d, message)) if d.header is None else None
                yield Stamp(channel.topic, stamp, message.log_time, partial(self._load, channel, message))

    def _load(self, channel: Channel, message: McapMessage) -> Message:
        d = self._decoder(channel)
        msg = self._decode(channel, d, message)
        return Message(channel.topic, d.msgtype, stamp_of(msg), message.log_time, msg)

    def _stamps(self, wanted: list[str], header: bool) -> Iterator[Stamp]:
        for channel, message in self._iter(wanted):
            if not header:
                yield Stamp(channel.topic, None, message.log_time)
                continue
            dec = self._decoder(channel)
            if dec.header is True:
                stamp = header_stamp_cdr(message.data)
            elif dec.header is None:
                stamp = stamp_of(self._decode(channel, dec, message))
            else:
                stamp = None
            yield Stamp(channel.topic, stamp, message.log_time)

    def close(self) -> None:
        self._stream.close()


def _cdr(store: Typestore, name: str) -> Callable[[bytes], object]:
    return lambda data: store.deserialize_cdr(data, name)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _first_record(f: BinaryIO, size: int) -> tuple[int, int, memoryview]:
    """The record after the magic: offset, opcode and body (lengths checked against the file)."""
    opcode, length = struct.unpack("<BQ", read_at(f, size, len(MCAP_MAGIC), 9))
    return len(MCAP_MAGIC), opcode, memoryview(read_at(f, size, len(MCAP_MAGIC) + 9, length))


def is_mcap(path: Path) -> bool:
    try:
        with Path(path).open("rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False

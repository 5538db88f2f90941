"""MCAP records read from untrusted bytes: every length checked against the file, chunks
decompressed with a bound, and a recovery scan for files a crashed recorder left behind.

The mcap library trusts the lengths it reads (a length field of 50 GB is read as such) and
needs the summary at the end of the file to find chunks quickly. Here the file is cut into
:class:`Span` s (one chunk, or a run of messages outside chunks) either from the summary's
chunk indexes or by reading the file once from the start; both passes of an ingest then read
the same spans, so they agree on what a damaged file holds. Each span knows the channels it holds
(the chunk index's message index offsets, or what the scan found), so a read of a few topics
opens only the spans that hold one of them: the latched ``/tf_static`` message is one chunk's
decompression, not the whole file's.
"""

from __future__ import annotations

import heapq
import io
import struct
import zlib
from array import array
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import BinaryIO, NamedTuple, overload

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Metadata, Schema

from tapvla_convert.sources.unpack import MAX_CHUNK_BYTES, decompress

MAGIC = b"\x89MCAP0\r\n"
_OPCODE_LEN = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel, sequence, log time, publish time
_KNOWN = {int(op) for op in Opcode}


class McapDamage(ValueError):
    """A record that cannot be read; ``offset`` is its byte position in the file."""

    def __init__(self, offset: int, what: str) -> None:
        super().__init__(f"{what} (record at byte {offset:,})")
        self.offset = offset
        self.what = what


class Span(NamedTuple):
    """Bytes ``[offset, end)`` of the file read together: one chunk record, or loose message records."""

    offset: int
    end: int
    start_ns: int
    end_ns: int
    chunk: bool
    #: The channel ids of the messages in it; ``None``: not known (every read opens the span).
    channels: frozenset[int] | None = None


class SpanTable(Sequence[Span]):
    """Spans in four int columns, a flag and a channel-set number each: a 10-minute recording has
    13,000 chunks, as :class:`Span` tuples 3 MB of small objects that live as long as the file is
    open and pin the heap pages of the summary parsed around them (the library's chunk index
    objects, 9 MB at open), so the RSS of a whole ingest grew by the recording's chunk count
    (docs/scaling.md, "Memory against episode length"). A :class:`Span` is made when asked for."""

    def __init__(self, spans: Iterable[Span] = ()) -> None:
        self._cols = (array("q"), array("q"), array("Q"), array("Q"))  # offset, end, start_ns, end_ns
        self._chunk = bytearray()
        self._set = array("i")  # index into _sets; -1: channels not known
        self._sets: list[frozenset[int]] = []
        self._number: dict[frozenset[int], int] = {}
        #: Per span: 1 once its chunk's CRC matched (a second pass over the open file skips the check).
        self.verified = bytearray()
        for span in spans:
            self.append(span)

    def append(self, span: Span) -> None:
        for col, v in zip(self._cols, span[:4]):
            col.append(v)
        self._chunk.append(span.chunk)
        self.verified.append(0)
        if span.channels is None:
            self._set.append(-1)
        else:
            k = self._number.get(span.channels)
            if k is None:
                k = self._number[span.channels] = len(self._sets)
                self._sets.append(span.channels)
            self._set.append(k)

    def __len__(self) -> int:
        return len(self._chunk)

    @overload
    def __getitem__(self, i: int) -> Span: ...
    @overload
    def __getitem__(self, i: slice) -> list[Span]: ...
    def __getitem__(self, i: int | slice) -> Span | list[Span]:
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        k = self._set[i]
        offset, end, start_ns, end_ns = (col[i] for col in self._cols)
        return Span(offset, end, start_ns, end_ns, bool(self._chunk[i]), None if k < 0 else self._sets[k])

    def __iter__(self) -> Iterator[Span]:
        return (self[i] for i in range(len(self)))

    def may_hold(self, channels: set[int]) -> list[int]:
        """Numbers of the spans that may hold a message of ``channels``, by (first log time, offset)."""
        hits = [k < 0 or not self._sets[k].isdisjoint(channels) for k in range(len(self._sets))]
        start, offset = self._cols[2], self._cols[0]
        picked = [i for i, k in enumerate(self._set) if k < 0 or hits[k]]
        return sorted(picked, key=lambda i: (start[i], offset[i]))


def shared(cache: dict[frozenset[int], frozenset[int]], ids: Iterable[int]) -> frozenset[int]:
    """``frozenset(ids)``, one object for spans with the same channels (a thousand chunks hold a few sets)."""
    key = frozenset(ids)
    return cache.setdefault(key, key)


class BoundedFile:
    """A read-only file whose ``read(n)`` never asks for more than the file still holds.

    Given to the mcap library, so a damaged length field cannot make it allocate gigabytes.
    (Not an ``io.RawIOBase``: the library would wrap it in a BufferedReader that closes it.)
    """

    def __init__(self, f: BinaryIO, size: int) -> None:
        self._f = f
        self._size = size

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._f.seek(offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def read(self, n: int = -1) -> bytes:
        left = max(0, self._size - self._f.tell())
        return self._f.read(left if n is None or n < 0 else min(n, left))


def read_at(f: BinaryIO, size: int, offset: int, length: int) -> bytes:
    """Exactly ``length`` bytes at ``offset``; McapDamage when the file does not hold them."""
    if offset < 0 or length < 0 or offset + length > size:
        raise McapDamage(offset, f"needs bytes {offset:,} to {offset + length:,}, the file has {size:,}")
    f.seek(offset)
    data = f.read(length)
    if len(data) != length:
        raise McapDamage(offset, f"only {len(data):,} of {length:,} bytes could be read")
    return data


def records(data: bytes | memoryview, base: int = 0) -> Iterator[tuple[int, int, memoryview]]:
    """``(offset, opcode, body)`` of each record in ``data`` (offsets counted from ``base``)."""
    view = memoryview(data)
    pos = 0
    while pos < len(view):
        if pos + 9 > len(view):
            raise McapDamage(base + pos, "a record header is cut off")
        opcode, length = _OPCODE_LEN.unpack_from(view, pos)
        if pos + 9 + length > len(view):
            raise McapDamage(base + pos, f"record declares {length:,} bytes, only {len(view) - pos - 9:,} follow")
        yield base + pos, opcode, view[pos + 9 : pos + 9 + length]
        pos += 9 + length


def parse_message(body: memoryview, offset: int) -> Message:
    if len(body) < _MESSAGE_HEAD.size:
        raise McapDamage(offset, f"message record of {len(body)} bytes is shorter than its {_MESSAGE_HEAD.size}-byte header")
    channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body, 0)
    # ``data`` is a view into the record (the chunk's decompressed bytes): copied only when decoded,
    # not for the many messages read for their header stamp or passed over (a quarter of ingest's reading).
    return Message(channel_id=channel_id, log_time=log_time, data=body[_MESSAGE_HEAD.size :],  # type: ignore[arg-type]
                   publish_time=publish_time, sequence=sequence)


def parse_record(body: memoryview, offset: int, kind: type) -> object:
    """A Schema, Channel or Metadata record (the library's parser, on bytes that bound every read)."""
    stream = ReadDataStream(io.BytesIO(bytes(body)))
    try:
        record = kind.read(stream)
    except Exception as exc:  # struct.error, EndOfFile, UnicodeDecodeError: the record is damaged
        raise McapDamage(offset, f"{kind.__name__} record cannot be parsed ({type(exc).__name__})") from None
    if stream.count > len(body):  # pragma: no cover - BytesIO cannot read past its end
        raise McapDamage(offset, f"{kind.__name__} record overruns its length")
    return record


def chunk_records(body: memoryview, offset: int, check_crc: bool = True) -> Iterator[tuple[int, int, memoryview]]:
    """The records inside a chunk record's ``body`` (CRC checked unless ``check_crc`` is False: a chunk
    already verified in this open file); offsets are within the chunk."""
    if len(body) < _CHUNK_HEAD.size:
        raise McapDamage(offset, "chunk header is cut off")
    _, _, size, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
    pos = _CHUNK_HEAD.size
    if pos + clen + 8 > len(body):
        raise McapDamage(offset, f"chunk's compression name declares {clen:,} bytes, more than the chunk holds")
    try:
        compression = bytes(body[pos : pos + clen]).decode("ascii")
    except UnicodeDecodeError:
        raise McapDamage(offset, "chunk's compression name is not text") from None
    pos += clen
    (dlen,) = struct.unpack_from("<Q", body, pos)
    pos += 8
    if pos + dlen > len(body):
        raise McapDamage(offset, f"chunk declares {dlen:,} bytes of records, only {len(body) - pos:,} follow")
    try:
        data = decompress(compression, body[pos : pos + dlen], size)
    except ValueError as exc:
        raise McapDamage(offset, f"chunk ({compression or 'uncompressed'}) {exc}") from None
    if check_crc and crc and zlib.crc32(data) != crc:
        raise McapDamage(offset, f"chunk's CRC does not match its data (stored {crc:#010x}, computed {zlib.crc32(data):#010x})")
    try:
        yield from records(data)
    except McapDamage as exc:
        raise McapDamage(offset, f"chunk content is damaged: {exc.what} at byte {exc.offset:,} of the chunk") from None


@dataclass
class Scan:
    """What one pass over the file from its start found (see :func:`scan_file`)."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    spans: SpanTable = field(default_factory=SpanTable)
    #: (count, first, last) log time per channel
    times: dict[int, list[int]] = field(default_factory=dict)
    #: End of the last record read whole: where the damage starts (the file size if none).
    good_until: int = 0
    #: The part of the file that is complete: the data section ended (DataEnd or footer seen).
    complete: bool = False
    #: Why reading stopped before the end, in words ("" when it did not).
    stopped: str = ""
    #: A chunk cut off by the end of the file: (its offset, bytes it declares, bytes present).
    cut_chunk: tuple[int, int, int] | None = None


def scan_file(f: BinaryIO, size: int) -> Scan:
    """Read every record from the start, up to the first one the file does not hold whole.

    Records up to there are kept (messages inside chunks counted and grouped as spans); a
    record cut off by the end of the file ends the scan (it is what a crash leaves); a chunk
    that is whole but cannot be decompressed or fails its CRC raises McapDamage.
    """
    out = Scan(good_until=len(MAGIC))
    pos = len(MAGIC)
    loose: list[int] = []  # offset, end, first, last of the current run of loose messages
    loose_ids: set[int] = set()  # and its channels
    sets: dict[frozenset[int], frozenset[int]] = {}

    def close_loose() -> None:
        if loose:
            out.spans.append(Span(loose[0], loose[1], loose[2], loose[3], False, shared(sets, loose_ids)))
            loose.clear()
            loose_ids.clear()

    while pos < size:
        if pos + 9 > size:
            out.stopped = f"a record header at byte {pos:,} is cut off"
            break
        f.seek(pos)
        opcode, length = _OPCODE_LEN.unpack(f.read(9))
        if opcode not in _KNOWN and opcode < 0x80:
            out.stopped = f"byte {pos:,} does not start a record (opcode {opcode:#04x})"
            break
        if pos + 9 + length > size:
            out.stopped = f"the {_name(opcode)} record at byte {pos:,} declares {length:,} bytes, only {size - pos - 9:,} follow"
            if opcode == Opcode.CHUNK:
                out.cut_chunk = (pos, length, size - pos - 9)
            break
        if opcode == Opcode.CHUNK and length > MAX_CHUNK_BYTES + 4096:
            raise McapDamage(pos, f"chunk declares {length:,} bytes, more than the {MAX_CHUNK_BYTES:,} accepted")
        if opcode in (Opcode.MESSAGE, Opcode.CHUNK, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
            body = memoryview(read_at(f, size, pos + 9, length))
        else:
            body = memoryview(b"")
        end = pos + 9 + length
        if opcode == Opcode.CHUNK:
            close_loose()
            lo, hi = None, None
            ids: set[int] = set()
            for off, op, rec in chunk_records(body, pos):
                if op == Opcode.MESSAGE:
                    m = parse_message(rec, pos)
                    _count(out.times, m)
                    ids.add(m.channel_id)
                    lo = m.log_time if lo is None else min(lo, m.log_time)
                    hi = m.log_time if hi is None else max(hi, m.log_time)
                elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                    _register(out, parse_record(rec, pos, Schema if op == Opcode.SCHEMA else Channel))
            if lo is not None and hi is not None:
                out.spans.append(Span(pos, end, lo, hi, True, shared(sets, ids)))
        elif opcode == Opcode.MESSAGE:
            m = parse_message(body, pos)
            _count(out.times, m)
            loose_ids.add(m.channel_id)
            if loose:
                loose[1], loose[2], loose[3] = end, min(loose[2], m.log_time), max(loose[3], m.log_time)
            else:
                loose.extend((pos, end, m.log_time, m.log_time))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            _register(out, parse_record(body, pos, Schema if opcode == Opcode.SCHEMA else Channel))
        elif opcode == Opcode.METADATA:
            out.metadata.append(parse_record(body, pos, Metadata))  # type: ignore[arg-type]
        elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
            close_loose()
            out.good_until = size if opcode == Opcode.FOOTER else end
            out.complete = True
            return out
        elif opcode == Opcode.HEADER and pos != len(MAGIC):
            out.stopped = f"a second MCAP header at byte {pos:,}"
            break
        pos = end
        out.good_until = pos
    close_loose()
    return out


def _name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"opcode {opcode:#04x}"


def _count(times: dict[int, list[int]], m: Message) -> None:
    entry = times.get(m.channel_id)
    if entry is None:
        times[m.channel_id] = [1, m.log_time, m.log_time]
    else:
        entry[0] += 1
        entry[1] = min(entry[1], m.log_time)
        entry[2] = max(entry[2], m.log_time)


def _register(out: Scan, record: object) -> None:
    if isinstance(record, Schema):
        out.schemas.setdefault(record.id, record)
    elif isinstance(record, Channel):
        out.channels.setdefault(record.id, record)


def span_messages(f: BinaryIO, size: int, span: Span, channels: set[int], check: bool = True) -> list[Message]:
    """The messages of ``channels`` in one span, in file order. ``check``: compare a chunk's CRC (``False``
    for a chunk whose CRC already matched in this open file: a second pass need not check it again)."""
    data = read_at(f, size, span.offset, span.end - span.offset)
    out: list[Message] = []
    if span.chunk:
        found = list(records(data, span.offset))
        if len(found) != 1:  # the chunk's own length (damaged) no longer spans what the index says
            raise McapDamage(span.offset, f"the chunk the index names here ({span.end - span.offset:,} bytes) holds "
                                          f"{len(found)} records, not one chunk record")
        _, opcode, body = found[0]
        if opcode != Opcode.CHUNK:
            raise McapDamage(span.offset, f"expected a chunk record, found {_name(opcode)}")
        for _, op, rec in chunk_records(body, span.offset, check):
            if op == Opcode.MESSAGE and len(rec) >= 2 and struct.unpack_from("<H", rec, 0)[0] in channels:
                out.append(parse_message(rec, span.offset))
        return out
    for off, op, rec in records(data, span.offset):
        if op == Opcode.MESSAGE and len(rec) >= 2 and struct.unpack_from("<H", rec, 0)[0] in channels:
            out.append(parse_message(rec, off))
    return out


def merged(f: BinaryIO, size: int, spans: SpanTable, channels: set[int]) -> Iterator[tuple[Span, Message]]:
    """Messages of ``channels`` over all spans in log-time order (ties: file order).

    A span known to hold none of ``channels`` is never read. The others are opened only when no
    message still queued is earlier than their first one, so at most the spans that overlap in
    time are held decoded at once; and a span joins the queue only then (the queue is not the
    whole file's spans). A chunk's CRC is checked the first time it is read from ``spans``.
    """
    todo = iter(spans.may_hold(channels))
    nxt = next(todo, None)  # the first span not queued yet, and its key
    key = None if nxt is None else (spans[nxt].start_ns, spans[nxt].offset, -1)
    queue: list[tuple[int, int, int, object]] = []  # (time, offset, -1, span number) or (time, offset, i, (span, message))
    while queue or nxt is not None:
        # Queue every span that sorts before the queue's head: the order is that of one heap of them all.
        while key is not None and (not queue or key <= queue[0][:3]):
            heapq.heappush(queue, (*key, nxt))
            nxt = next(todo, None)
            key = None if nxt is None else (spans[nxt].start_ns, spans[nxt].offset, -1)
        _, offset, index, item = heapq.heappop(queue)
        if index < 0:
            assert isinstance(item, int)
            span = spans[item]
            for i, m in enumerate(span_messages(f, size, span, channels, not spans.verified[item])):
                heapq.heappush(queue, (m.log_time, offset, i, (span, m)))
            if span.chunk:
                spans.verified[item] = 1
        else:
            yield item  # type: ignore[misc]

"""ROS 1 bags (format 2.0) read record by record from the start: bags whose index is missing
(the recorder died before writing it; ``rosbag reindex`` would add it) or damaged.

rosbags' reader needs the connection and chunk-info records at the end of the file. This
reader rebuilds what that index holds (connections, per-chunk times, the position of every
message in its chunk) from the chunks themselves, up to the first record the file does not
hold whole, and then reads messages exactly as rosbags does. Every length is checked
against the file and chunks are decompressed with a bound (:mod:`.unpack`).

It also guards rosbags' own reader of indexed bags (:func:`guard_chunks`): each chunk's
extent is checked against the file and its decompression bounded and named by position.
"""

from __future__ import annotations

import os
import struct
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

from rosbags.interfaces import Connection, ConnectionExtRosbag1, MessageDefinition, MessageDefinitionFormat
from rosbags.rosbag1.reader import Chunk, ChunkInfo, IndexData, Reader, decompressors, normalize
from rosbags.typesys.msg import normalize_msgtype

from tapvla_convert.sources.unpack import MAX_CHUNK_BYTES, decompress

MAGIC = b"#ROSBAG V2.0\n"
OP_MSGDATA, OP_BAGHEADER, OP_IDXDATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7
_KNOWN = {OP_MSGDATA, OP_BAGHEADER, OP_IDXDATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION}
_U32 = struct.Struct("<I")


class BagDamage(ValueError):
    """A record that cannot be read; ``offset`` is its byte position in the file (or chunk)."""

    def __init__(self, offset: int, what: str) -> None:
        super().__init__(f"{what} (record at byte {offset:,})")
        self.offset = offset
        self.what = what


def parse_fields(raw: bytes, offset: int) -> dict[str, bytes]:
    """A record header: ``len name=value`` fields."""
    fields: dict[str, bytes] = {}
    pos = 0
    while pos < len(raw):
        if pos + 4 > len(raw):
            raise BagDamage(offset, "a header field's length is cut off")
        (size,) = _U32.unpack_from(raw, pos)
        pos += 4
        if pos + size > len(raw):
            raise BagDamage(offset, f"a header field declares {size:,} bytes, more than its header holds")
        name, sep, value = raw[pos : pos + size].partition(b"=")
        if not sep:
            raise BagDamage(offset, "a header field has no '='")
        fields[name.decode("latin-1")] = value
        pos += size
    return fields


def _int(fields: dict[str, bytes], name: str, size: int, offset: int) -> int:
    value = fields.get(name)
    if value is None or len(value) != size:
        raise BagDamage(offset, f"header field {name!r} is missing or not {size} bytes")
    return int.from_bytes(value, "little")


def _text(fields: dict[str, bytes], name: str, offset: int) -> str:
    value = fields.get(name)
    if value is None:
        raise BagDamage(offset, f"header field {name!r} is missing")
    try:
        return value.decode("utf-8")
    except UnicodeDecodeError:
        raise BagDamage(offset, f"header field {name!r} is not UTF-8 text") from None


def _time(fields: dict[str, bytes], name: str, offset: int) -> int:
    value = fields.get(name)
    if value is None or len(value) != 8:
        raise BagDamage(offset, f"header field {name!r} is missing or not 8 bytes")
    sec, nsec = struct.unpack("<II", value)
    return sec * 1_000_000_000 + nsec


def records(data: bytes | memoryview, base: int) -> list[tuple[int, dict[str, bytes], memoryview]]:
    """``(offset, header fields, data)`` of each record in ``data``; BagDamage at the first that is not whole."""
    view = memoryview(data)
    out = []
    pos = 0
    while pos < len(view):
        rec, pos = read_record(view, pos, base)
        out.append(rec)
    return out


def read_record(view: memoryview, pos: int, base: int) -> tuple[tuple[int, dict[str, bytes], memoryview], int]:
    """The record at ``pos`` of ``view`` and the position after it (offsets reported from ``base``)."""
    at = base + pos
    if pos + 4 > len(view):
        raise BagDamage(at, "a record's header length is cut off")
    (hlen,) = _U32.unpack_from(view, pos)
    if pos + 4 + hlen + 4 > len(view):
        raise BagDamage(at, f"a record header declares {hlen:,} bytes, only {len(view) - pos - 4:,} follow")
    fields = parse_fields(bytes(view[pos + 4 : pos + 4 + hlen]), at)
    pos += 4 + hlen
    (dlen,) = _U32.unpack_from(view, pos)
    pos += 4
    if pos + dlen > len(view):
        raise BagDamage(at, f"a record declares {dlen:,} bytes of data, only {len(view) - pos:,} follow")
    return (at, fields, view[pos : pos + dlen]), pos + dlen


class RecoveringReader(Reader):
    """rosbags' ROS 1 bag reader with its index rebuilt from the chunks (see the module doc).

    After :meth:`open`, ``good_until`` is the end of the last chunk read whole, ``stopped``
    says why reading ended early ("" if it did not) and ``cut_chunk`` gives the chunk the
    end of the file cut off (offset, bytes declared, bytes present), if any.
    """

    def __init__(self, path: str | Path) -> None:
        super().__init__(path)
        self.good_until = 0
        self.size = 0
        self.stopped = ""
        self.cut_chunk: tuple[int, int, int] | None = None
        self.indexed = False

    def open(self) -> None:
        self.bio = self.path.open("rb")
        try:
            self._scan()
        except BaseException:
            self.bio.close()
            self.bio = None
            raise

    def _scan(self) -> None:
        assert self.bio is not None
        f = self.bio
        self.size = size = os.fstat(f.fileno()).st_size
        if f.read(len(MAGIC)) != MAGIC:
            raise BagDamage(0, "the file does not start with '#ROSBAG V2.0'")
        pos = len(MAGIC)
        conns: dict[int, Connection] = {}
        counts: dict[int, int] = defaultdict(int)
        indexes: dict[int, list[IndexData]] = defaultdict(list)
        self.good_until = pos
        first = True
        while pos < size:
            try:
                hlen, dlen, fields = self._head(pos, size)
            except BagDamage as exc:
                self.stopped = exc.what
                break
            op = _int(fields, "op", 1, pos) if "op" in fields else -1
            if op not in _KNOWN or (first and op != OP_BAGHEADER):
                self.stopped = f"byte {pos:,} does not start a bag record"
                break
            first = False
            datapos = pos + 8 + hlen
            if datapos + dlen > size:
                self.stopped = f"the record at byte {pos:,} declares {dlen:,} bytes of data, only {size - datapos:,} follow"
                if op == OP_CHUNK:
                    self.cut_chunk = (pos, dlen, size - datapos)
                break
            if op == OP_BAGHEADER:
                index_pos = _int(fields, "index_pos", 8, pos)
                self.indexed = 0 < index_pos < size  # a crashed recorder leaves 0; a cut file, a place past its end
            elif op == OP_CHUNK:
                self._chunk(pos, fields, datapos, dlen, conns, counts, indexes)
            elif op == OP_CONNECTION:
                f.seek(datapos)
                self._connection(pos, fields, f.read(dlen), conns)
            pos = datapos + dlen
            self.good_until = pos
        self.connections = [
            Connection(c.id, c.topic, c.msgtype, c.msgdef, c.digest, len(indexes[c.id]), c.ext, self) for c in conns.values()
        ]
        self.indexes = {c.id: sorted(indexes[c.id]) for c in self.connections}

    def _head(self, pos: int, size: int) -> tuple[int, int, dict[str, bytes]]:
        assert self.bio is not None
        if pos + 4 > size:
            raise BagDamage(pos, f"a record's header length at byte {pos:,} is cut off")
        self.bio.seek(pos)
        (hlen,) = _U32.unpack(self.bio.read(4))
        if pos + 8 + hlen > size:
            raise BagDamage(pos, f"the record header at byte {pos:,} declares {hlen:,} bytes, only {size - pos - 4:,} follow")
        fields = parse_fields(self.bio.read(hlen), pos)
        (dlen,) = _U32.unpack(self.bio.read(4))
        return hlen, dlen, fields

    def _chunk(self, pos: int, fields: dict[str, bytes], datapos: int, dlen: int, conns: dict[int, Connection],
               counts: dict[int, int], indexes: dict[int, list[IndexData]]) -> None:
        assert self.bio is not None
        compression = _text(fields, "compression", pos)
        usize = _int(fields, "size", 4, pos)
        if compression not in decompressors:
            raise BagDamage(pos, f"chunk compression {compression!r} is unknown (expected none, bz2 or lz4)")
        self.bio.seek(datapos)
        try:
            raw = decompress(compression, self.bio.read(dlen), usize)
        except ValueError as exc:
            raise BagDamage(pos, f"chunk ({compression}) {exc}") from None
        per: dict[int, int] = defaultdict(int)
        lo, hi = None, None
        try:
            for off, rf, data in records(raw, 0):
                op = _int(rf, "op", 1, off)
                if op == OP_CONNECTION:
                    self._connection(off, rf, bytes(data), conns)
                elif op == OP_MSGDATA:
                    conn = _int(rf, "conn", 4, off)
                    t = _time(rf, "time", off)
                    if conn not in conns:
                        raise BagDamage(off, f"message of connection {conn} before its connection record")
                    indexes[conn].append(IndexData(t, pos, off))
                    per[conn] += 1
                    lo, hi = (t, t) if lo is None or hi is None else (min(lo, t), max(hi, t))
        except BagDamage as exc:
            raise BagDamage(pos, f"chunk content is damaged: {exc.what} at byte {exc.offset:,} of the chunk") from None
        for conn, n in per.items():
            counts[conn] += n
        if lo is not None and hi is not None:
            self.chunk_infos.append(ChunkInfo(pos, lo, hi + 1, dict(per)))
        self.chunks[pos] = Chunk(dlen, datapos, lambda data, c=compression, n=usize: _unpack(c, data, n, pos))

    def _connection(self, pos: int, fields: dict[str, bytes], data: bytes, conns: dict[int, Connection]) -> None:
        cid = _int(fields, "conn", 4, pos)
        if cid in conns:
            return
        topic = normalize(_text(fields, "topic", pos))
        info = parse_fields(data, pos)
        latching = info.get("latching", b"").decode("latin-1")
        conns[cid] = Connection(
            cid, topic, normalize_msgtype(_text(info, "type", pos)),
            MessageDefinition(MessageDefinitionFormat.MSG, _text(info, "message_definition", pos)),
            _text(info, "md5sum", pos), 0,
            ConnectionExtRosbag1(info["callerid"].decode("latin-1") if "callerid" in info else None,
                                 int(latching) if latching.isdigit() else None),
            self,
        )


class ChunkError(ValueError):
    """A chunk whose data cannot be unpacked; ``offset`` is its record's byte position."""

    def __init__(self, offset: int, what: str) -> None:
        super().__init__(f"chunk at byte {offset:,}: {what}")
        self.offset = offset


def _unpack(compression: str, data: bytes, size: int | None, pos: int) -> bytes:
    try:
        return decompress(compression, data, size)
    except ValueError as exc:
        raise ChunkError(pos, f"{compression} data {exc}") from None


def guard_chunks(reader: Reader, size: int) -> None:
    """Check each chunk of an indexed bag against the file and bound its decompression.

    Raises ChunkError for a chunk the file does not hold; a chunk that later fails to unpack
    raises ChunkError naming its position.
    """
    names: dict[Callable[[bytes], bytes], str] = {fn: name for name, fn in decompressors.items()}
    for pos, chunk in list(reader.chunks.items()):
        if chunk.datapos + chunk.datasize > size or chunk.datasize > MAX_CHUNK_BYTES:
            raise ChunkError(pos, f"declares {chunk.datasize:,} bytes of data from byte {chunk.datapos:,}; the file has {size:,}")
        name = names.get(chunk.decompressor, "none")
        reader.chunks[pos] = chunk._replace(decompressor=lambda data, c=name, p=pos: _unpack(c, data, None, p))

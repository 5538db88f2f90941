"""Chunk decompression whose output is bounded, for containers read from untrusted bytes.

A chunk says how large it is once decompressed; a damaged or hostile one may say 50 GB, or
hold a small stream that expands without end. These decompressors never allocate more than
the size the chunk declares (itself capped at :data:`MAX_CHUNK_BYTES`) and fail, as a
:class:`ValueError` the readers turn into a RecordingError, when the data does not match it.
"""

from __future__ import annotations

import bz2
import io
from collections.abc import Callable

import lz4.frame
import zstandard

#: The largest chunk accepted, compressed or not. Recorders write chunks of about 1 MB (one
#: raw 4K image is 25 MB); anything near this is damage, and refusing it bounds memory.
MAX_CHUNK_BYTES = 1 << 30
_PIECE = 1 << 20


def decompress(compression: str, data: bytes | memoryview, size: int | None) -> bytes | memoryview:
    """``data`` decompressed with ``compression`` (``""``/``"none"``, ``zstd``, ``lz4``, ``bz2``).

    ``size``: the declared uncompressed size, which the result must have (``None``: unknown,
    then at most :data:`MAX_CHUNK_BYTES`). Raises ValueError on any mismatch or bad data.
    """
    if size is not None and size > MAX_CHUNK_BYTES:
        raise ValueError(f"declares {size:,} bytes uncompressed, more than the {MAX_CHUNK_BYTES:,} accepted")
    limit = MAX_CHUNK_BYTES if size is None else size
    if compression in ("", "none"):
        out = data
    elif compression == "zstd":
        out = _zstd(data, limit)
    elif compression == "lz4":
        out = _incremental(lz4.frame.LZ4FrameDecompressor().decompress, data, limit, "lz4")
    elif compression == "bz2":
        out = _incremental(bz2.BZ2Decompressor().decompress, data, limit, "bz2")
    else:
        raise ValueError(f"unknown compression {compression!r}")
    if size is not None and len(out) != size:
        raise ValueError(f"holds {len(out):,} bytes uncompressed, its header says {size:,}")
    return out


def _zstd(data: bytes | memoryview, limit: int) -> bytes:
    # Fast path: one frame whose header declares a size within the limit, decompressed in one call
    # (the streaming reader below costs ~60 % more). Several frames, no declared size, a size over
    # the limit or damage: the streaming reader, which bounds the output and names the fault.
    try:
        declared = zstandard.frame_content_size(data)
        if 0 <= declared <= limit:
            return zstandard.ZstdDecompressor().decompress(data, allow_extra_data=False)
    except zstandard.ZstdError:
        pass
    out = bytearray()
    try:
        with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data), read_across_frames=True) as reader:
            while True:
                piece = reader.read(min(_PIECE, limit - len(out) + 1))
                if not piece:
                    break
                out += piece
                if len(out) > limit:
                    raise ValueError(f"zstd data expands beyond the declared {limit:,} bytes")
    except zstandard.ZstdError as exc:
        raise ValueError(f"zstd data is corrupt ({exc})") from None
    return bytes(out)


def _incremental(step: Callable[..., bytes], data: bytes | memoryview, limit: int, name: str) -> bytes:
    """Decompress with a ``decompress(data, max_length)`` object, never past ``limit + 1`` bytes."""
    try:
        out = step(data, max_length=limit + 1)
    except (OSError, RuntimeError, EOFError, ValueError) as exc:  # bz2: OSError; lz4: RuntimeError
        raise ValueError(f"{name} data is corrupt ({exc})") from None
    if len(out) > limit:
        raise ValueError(f"{name} data expands beyond the declared {limit:,} bytes")
    return out

"""Per-message values of a long recording, appended one at a time into one buffer each.

A list of Python ints (or of small numpy arrays) costs 30 to 150 bytes per message, and every
small numpy array is its own ``malloc`` that pins the C heap between the big image buffers
freed around it: on a 10-minute recording that fragmentation cost more than the values
themselves (docs/scaling.md, "Memory against episode length"). These hold 8 bytes per
number in one growing buffer.

Given a folder (``spill``), a column keeps only its last :data:`BLOCK` values in memory and
writes the older ones, a block at a time, to a temporary file there with no name (unlinked
at once, so a killed run leaves nothing behind). Ingest's first pass spills the columns it
does not read back until the plan is made: what it holds per message then sits in the page
cache, not in the process, while the images go by.
"""

from __future__ import annotations

import os
import tempfile
from array import array
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

#: Values a spilling column keeps in memory (a block of 8,192 int64 is 64 KiB); read when a column is made.
BLOCK = 8192


class _Store:
    """Values of one array typecode: the older ones in a nameless temporary file (with ``spill``), the rest in memory."""

    __slots__ = ("_tail", "_dir", "_block", "_file", "_spilled")

    def __init__(self, typecode: str, spill: Path | None, block: int | None) -> None:
        self._tail = array(typecode)
        self._dir, self._block = spill, BLOCK if block is None else block
        self._file: IO[bytes] | None = None
        self._spilled = 0  # values in the file

    @property
    def typecode(self) -> str:
        return self._tail.typecode

    def add(self, value: float | int) -> None:
        self._tail.append(value)  # type: ignore[arg-type]
        self._full()

    def add_bytes(self, data: bytes) -> None:
        self._tail.frombytes(data)
        self._full()

    def _full(self) -> None:
        if self._dir is None or len(self._tail) < self._block:
            return
        if self._file is None:
            self._file = tempfile.TemporaryFile(dir=self._dir, buffering=0)  # unbuffered: ``read`` preads its descriptor
        self._file.write(self._tail.tobytes())
        self._spilled += len(self._tail)
        self._tail = array(self.typecode)

    def __len__(self) -> int:
        return self._spilled + len(self._tail)

    def get(self, i: int) -> float | int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError("column index out of range")
        i %= n
        if i >= self._spilled:
            return self._tail[i - self._spilled]
        return self.read(i, i + 1)[0].item()

    def read(self, lo: int, hi: int) -> np.ndarray:
        """Values ``lo .. hi - 1`` (``0 <= lo <= hi <= len``), a copy."""
        dtype = np.dtype(self.typecode)
        parts = []
        if lo < self._spilled:
            assert self._file is not None
            end = min(hi, self._spilled)
            size = dtype.itemsize
            data = os.pread(self._file.fileno(), (end - lo) * size, lo * size)
            if len(data) != (end - lo) * size:
                raise OSError(f"a column's temporary file gave {len(data)} of {(end - lo) * size} bytes")
            parts.append(np.frombuffer(data, dtype=dtype))
        a, b = max(lo, self._spilled) - self._spilled, hi - self._spilled
        if b > a:
            parts.append(np.frombuffer(self._tail, dtype=dtype)[a:b])
        if not parts:
            return np.zeros(0, dtype)
        return parts[0].copy() if len(parts) == 1 else np.concatenate(parts)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class Int64Column:
    """Integers (stamps, log times) as int64. A value outside int64 (a damaged uint64 time) turns
    the column into a plain list, so that the caller's range check still sees the value as read."""

    __slots__ = ("_a", "_list")

    def __init__(self, spill: Path | None = None, block: int | None = None) -> None:
        self._a = _Store("q", spill, block)
        self._list: list[int] | None = None

    def append(self, value: int) -> None:
        if self._list is None:
            try:
                self._a.add(value)
                return
            except OverflowError:
                self._list = self._a.read(0, len(self._a)).tolist()
                self._a.close()
        self._list.append(value)

    def __len__(self) -> int:
        return len(self._a) if self._list is None else len(self._list)

    def __getitem__(self, i: int) -> int:
        return int(self._a.get(i)) if self._list is None else self._list[i]

    def __iter__(self) -> Iterator[int]:
        return iter(self._list) if self._list is not None else iter(self._a.read(0, len(self._a)).tolist())

    def slice(self, lo: int, hi: int) -> np.ndarray:
        if self._list is not None:
            return np.asarray(self._list[lo:hi], dtype=np.int64)
        lo, hi, _ = slice(lo, hi).indices(len(self._a))
        return self._a.read(lo, max(lo, hi))

    def array(self) -> np.ndarray:
        """All values as int64; ``OverflowError`` when one is outside int64."""
        if self._list is not None:
            return np.asarray(self._list, dtype=np.int64)
        return self._a.read(0, len(self._a))


class FloatRows:
    """Float values (float64; ``typecode="f"``: float32), one scalar or one fixed-length vector per
    message (the first decides)."""

    __slots__ = ("_a", "_width", "_n")

    def __init__(self, spill: Path | None = None, block: int | None = None, typecode: str = "d") -> None:
        self._a = _Store(typecode, spill, block)
        self._width: int | None = None  # 0: scalars
        self._n = 0

    def append(self, value: float | np.ndarray) -> None:
        if isinstance(value, np.ndarray):
            width = value.size
            if self._width is None:
                self._width = width
            if width != self._width or width == 0:
                raise ValueError(f"a row of {width} values in a column of rows of {self._width}")
            self._a.add_bytes(np.ascontiguousarray(value, dtype=np.dtype(self._a.typecode)).tobytes())
        else:
            if self._width is None:
                self._width = 0
            if self._width != 0:
                raise ValueError(f"a scalar in a column of rows of {self._width}")
            self._a.add(float(value))
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def rows(self, lo: int, hi: int) -> np.ndarray:
        """Rows ``lo .. hi - 1`` (Python slice bounds, negative counted from the end): shape (k,) or (k, width)."""
        lo, hi, _ = slice(lo, hi).indices(self._n)
        hi = max(lo, hi)
        w = max(1, self._width or 0)
        out = self._a.read(lo * w, hi * w)
        return out.reshape(-1, w) if self._width else out

    def array(self) -> np.ndarray:
        return self.rows(0, self._n)

"""What ingest writes per episode while messages arrive: image rows and each gel's shear.

Both ways of reading a recording (two passes, or the single pass of :mod:`.onepass`) turn a
message into a workspace row with :func:`image_row` and feed frames to these writers, so
they make the same bytes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import lz4.block
import numpy as np
import pyarrow as pa

from tapvla_convert.config import ros2_type
from tapvla_convert.errors import RecordingError
from tapvla_convert.util.image_size import encoded_size
from tapvla_convert.sources.base import Message
from tapvla_convert.sources.decode import MAX_IMAGE_PIXELS, compressed_bytes, compressed_format, decode_image
from tapvla_convert.tactile import ShearEstimator
from tapvla_convert.util.columns import FloatRows, Int64Column
from tapvla_convert.util.memory import release_freed_memory
from tapvla_convert.workspace import ParquetSink

BATCH = 32  # image rows per parquet write (a row group)

IMAGE_SCHEMA = pa.schema([("frame_index", pa.int64()), ("stamp_ns", pa.int64()), ("format", pa.string()),
                          ("width", pa.int32()), ("height", pa.int32()), ("data", pa.binary())])

#: ``(stamp_ns, format, width, height, data)`` of one stored image.
Row = tuple[int, str, int, int, bytes]


class SpeculationFailed(Exception):
    """The single pass guessed wrong (see :mod:`.onepass`); internal, never reaches a user."""


def image_row(m: Message, kind: str, stamp: int, where: str) -> tuple[Row, np.ndarray | None, tuple[int, int] | None]:
    """A message -> its row (a camera's own JPEG / PNG bytes, else the pixels, losslessly), its RGB
    pixels when decoded (``None`` for kept compressed bytes) and its size, when readable."""
    if kind == "camera" and ros2_type(m.msgtype) == "sensor_msgs/msg/CompressedImage":
        data = compressed_bytes(m.msg, where)
        return (stamp, compressed_format(m.msg, where), 0, 0, data), None, encoded_size(data)
    rgb = decode_image(m.msg, where)
    fmt = "rgb8" if rgb.ndim == 3 else "mono8"
    return (stamp, fmt, rgb.shape[1], rgb.shape[0], np.ascontiguousarray(rgb).tobytes()), rgb, (rgb.shape[1], rgb.shape[0])


def check_size(sizes: dict[str, tuple[tuple[int, int], int]], name: str, size: tuple[int, int] | None, log_ns: int,
               where: str, t0: int) -> None:
    """Fail at the first image whose size (``None``: not readable from its header) differs from the
    stream's first: one episode never mixes sizes."""
    if size is None:
        return  # an encoding whose header we do not read: the export's decoder checks it
    if size[0] * size[1] > MAX_IMAGE_PIXELS:  # kept as bytes here: refuse now, not when annotate decodes it
        raise RecordingError(f"{where}: {name} image declares {size[0]}x{size[1]} pixels, more than any camera makes "
                             f"(limit {MAX_IMAGE_PIXELS:,}); the recording is damaged there")
    first = sizes.setdefault(name, (size, log_ns))
    if first[0] != size:
        (w0, h0), log0 = first
        raise RecordingError(
            f"{where} ({(log_ns - t0) / 1e9:.3f} s into the grid): {name} images change size from {w0}x{h0} "
            f"(the first image, log time {log0}) to {size[0]}x{size[1]}; an episode cannot mix image sizes. Split the "
            "recording at that time (e.g. `ros2 bag convert` / `mcap filter`) and ingest the parts")


class ImageOut:
    """Rows of one image stream for one episode, written in frame order as their messages arrive.

    Rows go to the file :data:`BATCH` at a time. ``hold`` more rows are kept back, so that
    :meth:`commit` can still end the episode up to ``hold`` frames earlier than fed.
    """

    def __init__(self, path: Path, n: int | None, hold: int = 0) -> None:
        self.path = path
        self.sink: ParquetSink | None = None  # opened at the first write, once the images show how they compress
        self.n = n  # frames expected (None: told at commit)
        self.hold = hold
        self.next = 0
        self.written = 0
        self.pending: dict[int, Row] = {}
        self.rows: list[tuple[int, int, str, int, int, bytes]] = []

    def put(self, local: int, row: Row) -> None:
        """Queue a frame's row; it is written once every earlier frame's row is in."""
        self.pending[local] = row
        while self.next in self.pending:
            self.rows.append((self.next, *self.pending.pop(self.next)))
            self.next += 1
        while len(self.rows) >= BATCH + self.hold:
            self._write(BATCH)

    def _write(self, count: int) -> None:
        batch, self.rows = self.rows[:count], self.rows[count:]
        if self.sink is None:
            self.sink = ParquetSink(self.path, IMAGE_SCHEMA, compression=image_compression(batch[0][2], [r[-1] for r in batch]))
        cols = list(zip(*batch))
        self.sink.write(pa.table([pa.array(c, t) for c, t in zip(cols, IMAGE_SCHEMA.types)], schema=IMAGE_SCHEMA))
        self.written += len(batch)
        release_freed_memory()  # the batch's image buffers are free now (a long episode's RSS stays flat)

    def commit(self, n: int | None = None) -> None:
        """Write the rows of frames ``0 .. n - 1`` (``n``: as told at construction) and put the file in place."""
        n = self.n if n is None else n
        assert n is not None
        if self.next < n:
            raise RecordingError(f"{self.path.name}: {n - self.next} frames got no image")
        if self.written > n:
            raise SpeculationFailed(f"{self.path.name}: {self.written} rows written, the episode has {n}")
        self.rows = self.rows[:n - self.written]
        while self.rows:
            self._write(BATCH)
        if self.sink is None:
            self.sink = ParquetSink(self.path, IMAGE_SCHEMA, compression="none")
        self.sink.commit()

    def abort(self) -> None:
        if self.sink is not None:
            self.sink.abort()


#: lz4 is used where it saves at least this share of a raw image stream's bytes.
LZ4_MIN_SAVING = 0.1
_SAMPLES = 4


def image_compression(fmt: str, data: list[bytes]) -> str:
    """``"lz4"`` or ``"none"`` for a stream's image file: its format, and how well a few of its first images compress.

    JPEG and PNG bytes are already entropy-coded (lz4 takes 2 % off) and are written as they are. Raw
    pixels vary: lz4 takes two thirds off a rendered camera image and half off gel images that went
    through a video codec, and nothing off images with sensor noise, where it costs ~50 ms per
    100 frames of the paper rig for no gain. Decided from the data only, so reruns write the same bytes.
    """
    if fmt in ("jpeg", "png") or not data:
        return "none"
    picks = sorted({round(i * (len(data) - 1) / max(1, _SAMPLES - 1)) for i in range(_SAMPLES)})
    sample = b"".join(data[i] for i in picks)
    if not sample:
        return "none"
    return "lz4" if len(lz4.block.compress(sample, store_size=False)) <= (1 - LZ4_MIN_SAVING) * len(sample) else "none"


class ShearTrack:
    """One gel's pooled shear over one episode, computed frame by frame in frame order.

    ``time_of(local)``: the frame's grid time; ``grasped(local)``: whether the gripper holds
    something then, ``None`` while that is not known yet (the frame waits);
    ``invalid(local)``: a silent sensor (``silent_policy: invalid``), no field.
    """

    def __init__(self, estimator: ShearEstimator, time_of: Callable[[int], int], grasped: Callable[[int], bool | None],
                 invalid: Callable[[int], bool] | None = None, spill: Path | None = None) -> None:
        self.est = estimator
        self.time_of, self.grasped, self.invalid = time_of, grasped, invalid
        self.next = 0
        self.pending: dict[int, tuple[np.ndarray, str]] = {}
        # Per frame: the pooled field (float32, in one column: thousands of small arrays would
        # fragment the heap of a long episode; with ``spill``, its older rows wait on disk), the
        # reset flag and the base frame's time.
        self.pooled = FloatRows(spill, typecode="f")
        self.resets: list[bool] = []
        self.base_ts = Int64Column()
        #: The grasp state each computed frame was given: the single pass checks its guesses against them.
        self.used: list[bool] = []

    def add(self, local: int, rgb: np.ndarray, where: str) -> None:
        self.pending[local] = (rgb, where)

    def advance(self) -> None:
        """Compute every frame whose image and grasp state are in, in order."""
        while self.next in self.pending:
            r = self.next
            grasped = self.grasped(r)
            if grasped is None:
                return
            img, where = self.pending.pop(r)
            if r == 0:
                self.est.reset()
            if self.invalid is not None and self.invalid(r):
                # Silent sensor (silent_policy: invalid): no field, and the base stays as it was.
                self.pooled.append(np.zeros(self.est.rows * self.est.cols * 2, np.float32))
                self.resets.append(False)
                self.base_ts.append(self.base_ts[-1] if self.base_ts else self.time_of(0))
            else:
                try:
                    step = self.est.step(self.time_of(r), img, grasped)
                except ValueError as exc:
                    raise RecordingError(f"{where}: {exc}") from None
                self.pooled.append(np.asarray(step.pooled, dtype=np.float32).ravel())
                self.resets.append(step.reset)
                self.base_ts.append(step.base_t_ns)
            self.used.append(grasped)
            self.next += 1

    def result(self, n: int) -> tuple[np.ndarray, list[bool], list[int]]:
        """Pooled fields (n, rows, cols, 2), reset flags and base frame indices of frames ``0 .. n - 1``."""
        if self.next < n:
            raise RecordingError(f"{n - self.next} tactile frames got no image")
        times = np.array([self.time_of(r) for r in range(n)], dtype=np.int64)
        base = np.searchsorted(times, self.base_ts.slice(0, n)).tolist()
        pooled = self.pooled.rows(0, n)
        return pooled.reshape(n, self.est.rows, self.est.cols, 2), self.resets[:n], base

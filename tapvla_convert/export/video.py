"""Streaming video encoding with PyAV: frames go to the encoder one at a time, never all in memory.

LeRobot's defaults: AV1 with libsvtav1, yuv420p, GOP 2, CRF 30; H.264 (libx264) as an
option. Timestamps are exact: frame ``i`` of a stream has ``pts = i`` in a ``1/fps`` time
base, so its time is ``i / fps`` whatever the container does with floats.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from tapvla_convert.errors import ExportError
from tapvla_convert.util.threads import thread_budget

CODECS = {"av1": "libsvtav1", "h264": "libx264"}
os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration per file otherwise


@dataclass(frozen=True)
class VideoSettings:
    codec: str = "av1"
    pix_fmt: str = "yuv420p"
    gop: int = 2
    crf: int = 30
    preset: int | None = 12  # svt-av1 speed preset (0 slowest .. 13 fastest): 12 as LeRobot 0.4 encodes

    def encoder(self) -> str:
        if self.codec not in CODECS:
            raise ExportError(f"unknown video codec {self.codec!r}; use {' or '.join(CODECS)}")
        return CODECS[self.codec]

    def options(self) -> dict[str, str]:
        opts = {"g": str(self.gop), "crf": str(self.crf)}
        if self.preset is not None and self.codec == "av1":
            opts["preset"] = str(self.preset)
        threads = thread_budget()
        if threads is not None and self.codec == "av1":
            # SVT-AV1's output does not depend on its thread count (x264's does: left at its default).
            opts["svtav1-params"] = f"lp={threads}"
        return opts


class VideoWriter:
    """One video file: ``write`` RGB frames of a fixed size; ``close`` flushes the encoder."""

    def __init__(self, path: Path, width: int, height: int, fps: int, settings: VideoSettings = VideoSettings()) -> None:
        if width % 2 or height % 2:
            raise ExportError(f"{path}: {width}x{height} frames cannot be encoded as {settings.pix_fmt}; "
                              "the size must be even (use --resize)")
        self.path = Path(path)
        self.width, self.height, self.fps = width, height, fps
        self.frames = 0
        try:
            self._container = av.open(str(self.path), "w", format="mp4")
            self._stream = self._container.add_stream(settings.encoder(), rate=fps, options=settings.options())
        except (av.FFmpegError, ValueError) as exc:
            raise ExportError(f"{path}: cannot start the {settings.encoder()} encoder: {exc}") from None
        self._stream.width, self._stream.height = width, height
        self._stream.pix_fmt = settings.pix_fmt
        self._stream.time_base = Fraction(1, fps)

    def write(self, rgb: np.ndarray) -> None:
        if rgb.shape != (self.height, self.width, 3):
            raise ExportError(f"{self.path}: frame {self.frames} is {rgb.shape[1]}x{rgb.shape[0]}, the video is "
                              f"{self.width}x{self.height}")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = self.frames
        frame.time_base = Fraction(1, self.fps)
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()

    def abort(self) -> None:
        try:
            self._container.close()
        except av.FFmpegError:
            pass
        self.path.unlink(missing_ok=True)


def probe_frames(path: Path) -> list[float]:
    """Decoded frame times (seconds) of the first video stream: what a reader will see."""
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            return [float(f.pts * f.time_base) for f in container.decode(stream)]
    except (av.FFmpegError, IndexError) as exc:
        raise ExportError(f"{path}: cannot decode the video: {exc}") from None


class VideoConcat:
    """One video file made of whole encoded videos, one after another, their packets copied
    (no second encode): how the v3.0 writer packs episodes into shared files. Each part must
    come from the same encoder settings and frame size (their streams are interchangeable)."""

    def __init__(self, path: Path, fps: int) -> None:
        self.path = Path(path)
        self.fps = fps
        self.frames = 0
        self._container: av.container.OutputContainer | None = None
        self._stream: av.VideoStream | None = None
        self._last_dts: int | None = None
        self._time_base: Fraction | None = None

    def append(self, part: Path) -> int:
        """Copy every packet of ``part`` after what the file holds; returns its frame count."""
        try:
            with av.open(str(part)) as src:
                ist = src.streams.video[0]
                if self._container is None:
                    self._container = av.open(str(self.path), "w", format="mp4")
                    if hasattr(self._container, "add_stream_from_template"):  # PyAV >= 14: copy, no encoder
                        self._stream = self._container.add_stream_from_template(ist, opaque=True)
                    else:
                        self._stream = self._container.add_stream(template=ist)
                    self._time_base = ist.time_base
                elif ist.time_base != self._time_base:  # dts are compared across parts in this unit
                    raise ExportError(f"{part}: time base {ist.time_base}, the file's first part {self._time_base}")
                # The part's timestamps start at 0: shift them by the frames before it (exact in 1/fps units).
                shift = Fraction(self.frames, self.fps) / ist.time_base
                if shift.denominator != 1:
                    raise ExportError(f"{part}: time base {ist.time_base} cannot place frame {self.frames} at {self.fps} fps")
                n = 0
                for packet in src.demux(ist):
                    if packet.pts is None:  # the demuxer's end-of-stream marker
                        continue
                    dts = packet.pts if packet.dts is None else packet.dts
                    packet.pts, packet.dts = packet.pts + int(shift), dts + int(shift)
                    if self._last_dts is not None and packet.dts <= self._last_dts:
                        packet.dts = self._last_dts + 1  # a reordering delay across the joint
                    self._last_dts = packet.dts
                    packet.stream = self._stream
                    self._container.mux(packet)
                    n += 1
        except OSError:
            raise  # a full disk (PyAV's OSError is an FFmpegError too): export_dataset reports it and cleans up
        except (av.FFmpegError, IndexError) as exc:
            raise ExportError(f"{self.path}: cannot append {part}: {exc}") from None
        self.frames += n
        return n

    def close(self) -> None:
        if self._container is not None:
            self._container.close()

    def abort(self) -> None:
        try:
            self.close()
        except av.FFmpegError:
            pass
        self.path.unlink(missing_ok=True)

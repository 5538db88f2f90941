"""Frame-coded synthetic recordings: every camera image carries its index in its stream, the gels
are rendered for real (so they carry shear), and a stored image can be traced to the message it
came from. With black images a wrong image choice leaves every byte as it was; with these it
changes the bytes and is named.

The camera code is 16 blocks, black or white, of a grid over the image (the bits of the frame's
index in its stream) on a mid-grey ground: large enough to survive JPEG at any quality the rig uses.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tapvla_convert.sources import decode_image, open_recording
from tapvla_convert.config import load_rig
from tapvla_convert.workspace import Workspace

BITS = 16
_COLS, _ROWS = 8, 2  # the blocks' grid over the top half of the image


class CodedRenderer:
    """Stands in for the synthetic camera renderer: image ``i`` of a stream shows ``i`` in blocks."""

    def __init__(self, model, texture) -> None:  # noqa: ANN001 - mirrors CameraRenderer
        self._shape = (model.height, model.width, 3)
        self._next = 0

    def render(self, *args: object, **kwargs: object) -> np.ndarray:
        img = encode(self._next, self._shape)
        self._next += 1
        return img


def _blocks(shape: tuple[int, ...]) -> Iterator[tuple[int, slice, slice]]:
    h, w = shape[0], shape[1]
    bh, bw = h // 2 // _ROWS, w // _COLS
    for b in range(BITS):
        r, c = divmod(b, _COLS)
        yield b, slice(r * bh, (r + 1) * bh), slice(c * bw, (c + 1) * bw)


def encode(index: int, shape: tuple[int, ...]) -> np.ndarray:
    img = np.full(shape, 128, np.uint8)
    for b, rows, cols in _blocks(shape):
        img[rows, cols] = 255 if (index >> b) & 1 else 0
    return img


def decode(img: np.ndarray) -> int:
    """The index an image of :func:`encode` carries (each block's centre read, so JPEG edges do not matter)."""
    index = 0
    for b, rows, cols in _blocks(img.shape):
        r0, r1, c0, c1 = rows.start, rows.stop, cols.start, cols.stop
        h4, w4 = (r1 - r0) // 4, (c1 - c0) // 4
        centre = img[r0 + h4: r1 - h4, c0 + w4: c1 - w4].mean()
        assert centre < 64 or centre > 192, f"block {b} reads {centre:.0f}: not a coded image"
        index |= int(centre > 128) << b
    return index


def coded_rendering(mp: pytest.MonkeyPatch) -> None:
    """Make the recorder draw frame-coded camera images (the gels stay rendered with their loads)."""
    mp.setattr("tapvla_convert.synth.recorder.CameraRenderer", CodedRenderer)


def check_images_trace_to_their_messages(ws: Workspace, recording: Path) -> int:
    """Every stored image is the recording's message whose stamp its frame table gives: a camera image by
    its code (the recorded message carrying the same code must have that stamp), a gel image by its
    pixels (the message recorded at that stamp). Returns the number of images checked."""
    cfg = load_rig(ws.rig_path())
    cams = {c.stream.topic: c.name for c in cfg.cameras}
    gels = {t.stream.topic: t.name for t in cfg.tactile}
    by_code: dict[str, dict[int, list[tuple[int, int]]]] = {name: {} for name in cams.values()}
    by_stamp: dict[str, dict[int, np.ndarray]] = {name: {} for name in gels.values()}
    with open_recording(recording, cfg.msg_paths) as rec:
        for m in rec.messages(sorted(cams | gels)):
            img = decode_image(m.msg, m.topic)
            if m.topic in cams:
                by_code[cams[m.topic]].setdefault(decode(img), []).append((int(m.stamp_ns or 0), int(m.log_ns)))
            else:
                by_stamp[gels[m.topic]][int(m.stamp_ns or 0)] = img
    checked = 0
    for eid in ws.episodes():
        cols = ws.frames(eid).to_pydict()
        for cam in cams.values():
            for fi, img in ws.iter_images(eid, "cameras", cam):
                want = int(cols[f"stamp_ns.{cam}"][fi])
                sent = by_code[cam].get(decode(img), [])
                # A message stamped 0 is placed at its log time less the stream's latency (docs/sync.md).
                ok = [st for st, log in sent if st == want or (st == 0 and abs(log - want) < 10**8)]
                assert ok, (f"{eid} frame {fi} camera {cam}: the stored image is message(s) stamped "
                            f"{[st for st, _ in sent]}, the frame table says {want}")
                checked += 1
        for gel in gels.values():
            for fi, img in ws.iter_images(eid, "tactile", gel):
                want = int(cols[f"stamp_ns.{gel}"][fi])
                assert np.array_equal(img, by_stamp[gel][want]), f"{eid} frame {fi} gel {gel}: not the image recorded at {want}"
                checked += 1
    return checked

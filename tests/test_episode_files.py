"""The per-episode writers ingest feeds (tapvla_convert/ingest/episode_files.py): rows, row groups, compression, shear order."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from tapvla_convert.config import FlowParams
from tapvla_convert.ingest.episode_files import BATCH, ImageOut, ShearTrack, SpeculationFailed, image_compression
from tapvla_convert.errors import RecordingError
from tapvla_convert.tactile import ShearEstimator


def _row(k: int, data: bytes = b"x" * 100) -> tuple[int, str, int, int, bytes]:
    return (1000 + k, "rgb8", 10, 1, data)


def test_rows_arriving_out_of_order_are_written_in_frame_order_in_groups_of_32(tmp_path: Path) -> None:
    out = ImageOut(tmp_path / "cam.parquet", 70)
    for k in [*range(69, 34, -1), *range(35)]:
        out.put(k, _row(k))
    out.commit()
    f = pq.ParquetFile(tmp_path / "cam.parquet")
    assert [f.metadata.row_group(i).num_rows for i in range(f.num_row_groups)] == [BATCH, BATCH, 70 - 2 * BATCH]
    assert f.read().column("frame_index").to_pylist() == list(range(70))
    assert f.read().column("stamp_ns").to_pylist() == [1000 + k for k in range(70)]


def test_held_back_rows_let_the_episode_end_earlier_with_the_same_file(tmp_path: Path) -> None:
    ref = ImageOut(tmp_path / "ref.parquet", 50)
    for k in range(50):
        ref.put(k, _row(k))
    ref.commit()
    held = ImageOut(tmp_path / "held.parquet", None, hold=10)
    for k in range(58):  # 8 frames more than the episode turns out to have
        held.put(k, _row(k))
    assert held.written == 32  # a batch waits until `hold` rows stand behind it
    held.commit(50)
    assert (tmp_path / "held.parquet").read_bytes() == (tmp_path / "ref.parquet").read_bytes()


def test_an_episode_shorter_than_what_was_written_is_refused_and_a_missing_frame_named(tmp_path: Path) -> None:
    out = ImageOut(tmp_path / "a.parquet", None, hold=2)
    for k in range(40):
        out.put(k, _row(k))
    with pytest.raises(SpeculationFailed):
        out.commit(20)
    out.abort()
    assert not list(tmp_path.iterdir())
    gap = ImageOut(tmp_path / "b.parquet", 5)
    for k in (0, 1, 3, 4):
        gap.put(k, _row(k))
    with pytest.raises(RecordingError, match="b.parquet: 3 frames got no image"):
        gap.commit()
    gap.abort()


def test_compression_follows_the_images() -> None:
    rng = np.random.default_rng(0)
    noise = [rng.integers(0, 256, 320 * 240 * 3, dtype=np.uint8).tobytes() for _ in range(8)]
    smooth = [cv2.resize(rng.integers(0, 256, (6, 8, 3), dtype=np.uint8), (320, 240)).tobytes() for _ in range(8)]
    assert image_compression("rgb8", noise) == "none"  # sensor noise: lz4 takes nothing off
    assert image_compression("rgb8", smooth) == "lz4"
    assert image_compression("jpeg", smooth) == "none"  # entropy-coded already, whatever the bytes
    assert image_compression("rgb8", []) == "none"
    assert image_compression("rgb8", smooth) == image_compression("rgb8", list(smooth))  # the data alone decides


def test_a_shear_track_computes_frames_in_order_once_their_grasp_state_is_known() -> None:
    rng = np.random.default_rng(1)
    base = cv2.GaussianBlur(rng.integers(0, 256, (240, 320), dtype=np.uint8), (0, 0), 2)
    shifted = [np.roll(base, k, axis=1) for k in range(6)]
    known: dict[int, bool] = {}
    est = ShearEstimator(FlowParams(), 6, 8)
    track = ShearTrack(est, lambda r: r * 100_000_000, lambda r: known.get(r))
    for r in (2, 0, 1):
        track.add(r, shifted[r], f"frame {r}")
    track.advance()
    assert track.next == 0  # no grasp state yet: nothing computed
    known.update({0: False, 1: False})
    track.advance()
    assert track.next == 2  # frame 2 waits for its grasp state
    known[2] = True
    track.advance()
    pooled, resets, base_frames = track.result(3)
    assert resets == [True, False, True] and base_frames == [0, 0, 2] and track.used == [False, False, True]
    ref = ShearEstimator(FlowParams(), 6, 8)
    for r, g in enumerate([False, False, True]):
        np.testing.assert_array_equal(ref.step(r * 100_000_000, shifted[r], g).pooled, pooled[r])
    with pytest.raises(RecordingError, match="1 tactile frames got no image"):
        track.result(4)

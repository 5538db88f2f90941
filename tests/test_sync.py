"""Synchronisation onto the frame grid: exact grid times, the four policies, tolerances, runs."""

from __future__ import annotations

import numpy as np
import pytest

from tapvla_convert.errors import RecordingError
from tapvla_convert.ingest.sync import common_span, frame_grid, select, stale_runs, take, take_at

MS = 1_000_000


@pytest.mark.parametrize("fps", [10, 15, 30, 7])
def test_grid_is_exact_and_never_drifts(fps: int) -> None:
    t0 = 1_765_000_000_123_456_789
    grid = frame_grid(t0, t0 + 3600 * 1_000_000_000, fps)  # an hour
    assert grid.dtype == np.int64
    assert grid.size == 3600 * fps + 1
    k = np.arange(grid.size, dtype=np.int64)
    assert np.array_equal(grid - t0, (k * 1_000_000_000) // fps)
    assert grid[-1] - t0 == 3600 * 1_000_000_000
    if 1_000_000_000 % fps == 0:
        assert np.all(np.diff(grid) == 1_000_000_000 // fps)


def test_grid_stops_at_the_end() -> None:
    assert frame_grid(0, 250 * MS, 10).tolist() == [0, 100 * MS, 200 * MS]
    assert frame_grid(5, 4, 10).size == 0


def test_nearest_picks_the_closest_and_flags_far_ones() -> None:
    stamps = np.array([0, 90, 210, 400]) * MS
    grid = np.array([0, 100, 200, 300]) * MS
    sel = select(stamps, grid, "nearest", 30 * MS)
    assert sel.index.tolist() == [0, 1, 2, 2]  # 300: 90 ms from 210, 100 ms from 400
    assert sel.stale.tolist() == [False, False, False, True]


def test_nearest_tie_takes_the_earlier_message() -> None:
    sel = select(np.array([0, 100]) * MS, np.array([50]) * MS, "nearest", 60 * MS)
    assert sel.index.tolist() == [0]


def test_hold_never_looks_ahead() -> None:
    stamps = np.array([10, 150, 160]) * MS
    grid = np.array([0, 100, 150, 200, 400]) * MS
    sel = select(stamps, grid, "hold", 100 * MS)
    assert sel.index.tolist() == [0, 0, 1, 2, 2]
    # Nothing before the first message; 240 ms old at 400 ms.
    assert sel.stale.tolist() == [True, False, False, False, True]
    values = np.array([0.0, 1.0, 1.0])
    assert take(values, sel).tolist() == [0.0, 0.0, 1.0, 1.0, 1.0]  # a command is held, never blended


def test_interpolate_is_linear_and_exact_on_stamps() -> None:
    stamps = np.array([0, 10, 20, 30]) * MS
    values = np.array([[0.0, 1.0], [1.0, 3.0], [2.0, 5.0], [3.0, 7.0]])
    grid = np.array([0, 5, 10, 27, 30]) * MS
    sel = select(stamps, grid, "interpolate", 10 * MS)
    out = take(values, sel)
    assert np.allclose(out, [[0, 1], [0.5, 2], [1, 3], [2.7, 6.4], [3, 7]])
    assert not sel.stale.any()


def test_interpolate_refuses_gaps_and_extrapolation() -> None:
    stamps = np.array([0, 10, 200]) * MS
    grid = np.array([5, 100, 250, -5]) * MS
    sel = select(stamps, grid, "interpolate", 20 * MS)
    assert sel.stale.tolist() == [False, True, True, True]


def test_take_recovers_a_smooth_signal_within_tolerance() -> None:
    rng = np.random.default_rng(0)
    stamps = np.cumsum(rng.integers(9 * MS, 11 * MS, 300))  # ~100 Hz with jitter
    signal = lambda t: np.sin(t / 1e9 * 2.0)  # noqa: E731
    grid = frame_grid(int(stamps[0]), int(stamps[-1]), 10)
    got = take(signal(stamps), select(stamps, grid, "interpolate", 20 * MS))
    # Linear interpolation error <= h^2/8 * max|f''| with h = 11 ms, |f''| <= 4.
    assert np.abs(got - signal(grid)).max() <= (0.011**2) / 8 * 4 + 1e-12


def _gripper_width(t_s: np.ndarray) -> np.ndarray:
    """Open, then closing at 0.15 m/s from 1.013 s until it stops on an object 43 mm wide at 1.26 s, opening at 2.2 s."""
    closing = np.maximum(0.08 - 0.15 * (t_s - 1.013), 0.08 - 0.15 * 0.247)
    opening = np.minimum(0.08 - 0.15 * 0.247 + 0.15 * (t_s - 2.2), 0.08)
    return np.where(t_s < 1.013, 0.08, np.where(t_s < 2.2, closing, opening))


def test_corners_puts_a_grippers_starts_and_stops_where_its_straight_runs_meet() -> None:
    stamps = np.cumsum(np.full(100, 33_333_333))  # 30 Hz joint states
    grid = np.arange(0.1, 3.0, 0.001) * 1e9
    grid = grid.astype(np.int64)
    values = _gripper_width(stamps / 1e9)
    sel = select(stamps, grid, "corners", 100 * MS)
    linear, corners = take(values, sel), take_at(stamps, values, grid, sel, "corners")
    truth = _gripper_width(grid / 1e9)
    # Linear interpolation cuts each corner by up to speed x period / 4 = 1.25 mm of width.
    assert 1.0e-3 < np.abs(linear - truth).max() <= 0.15 * (1 / 30) / 4 + 1e-9
    assert np.abs(corners - truth).max() < 1e-9
    # Elsewhere it is the straight line; the plain policy and 2-D values take the same path.
    assert np.array_equal(take_at(stamps, values, grid, sel, "interpolate"), linear)
    both = take_at(stamps, np.stack([values, 2 * values], 1), grid, sel, "corners")
    assert np.allclose(both, np.stack([corners, 2 * corners], 1), atol=1e-12)
    # On a noisy or smooth signal it stays within the two messages' range, as the line does.
    rng = np.random.default_rng(1)
    noisy = values + rng.normal(0.0, 5e-5, values.size)
    got = take_at(stamps, noisy, grid, sel, "corners")
    lo, hi = noisy[sel.index], noisy[sel.index_hi]
    assert np.all((got >= np.minimum(lo, hi) - 1e-15) & (got <= np.maximum(lo, hi) + 1e-15))
    assert np.abs(got - truth).max() < np.abs(take(noisy, sel) - truth).max()


def test_unknown_policy_and_unsorted_stamps() -> None:
    with pytest.raises(ValueError, match="policy"):
        select(np.array([0]), np.array([0]), "cubic", 1)
    with pytest.raises(ValueError, match="sorted"):
        select(np.array([5, 1]), np.array([0]), "hold", 1)


def test_common_span_and_its_errors() -> None:
    assert common_span({"a": np.array([0, 50]), "b": np.array([10, 40, 60])}) == (10, 50)
    with pytest.raises(RecordingError, match="no messages"):
        common_span({"a": np.array([1]), "b": np.array([], dtype=np.int64)})
    with pytest.raises(RecordingError, match="never overlap"):
        common_span({"a": np.array([0, 5]), "b": np.array([10, 20])})


def test_stale_runs() -> None:
    assert stale_runs(np.array([0, 1, 1, 0, 1, 0, 0, 1], bool)) == [(1, 3), (4, 5), (7, 8)]
    assert stale_runs(np.zeros(4, bool)) == []

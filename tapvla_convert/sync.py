"""Synchronisation of recorded streams onto the dataset's fixed frame grid.

The grid is ``t0 + k * 1e9 / fps`` (int64 ns, computed as ``t0 + (k * 1e9) // fps`` so
frame times never drift). Per stream, a policy takes the value at each grid time:

* ``nearest``: the message closest in time (ties: the earlier one); stale when it is
  further than the tolerance.
* ``hold``: the latest message at or before the grid time (booleans, gripper
  commands: never interpolated); stale when it is older than the tolerance.
* ``interpolate``: linear between the messages either side; stale when either side is
  further than the tolerance (or missing).

All functions are pure and work on sorted int64 stamp arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import RecordingError

POLICIES = ("nearest", "hold", "interpolate")


def frame_grid(t0_ns: int, t_end_ns: int, fps: int) -> np.ndarray:
    """Grid times from ``t0`` to at most ``t_end`` inclusive, exactly ``1/fps`` apart (int64 ns)."""
    if t_end_ns < t0_ns:
        return np.zeros(0, dtype=np.int64)
    n = (int(t_end_ns) - int(t0_ns)) * fps // 1_000_000_000 + 1
    k = np.arange(n, dtype=np.int64)
    return np.int64(t0_ns) + (k * 1_000_000_000) // fps


def common_span(stamps: dict[str, np.ndarray], tolerances_ns: dict[str, int] | None = None) -> tuple[int, int]:
    """The span where every stream is present: latest first stamp to earliest last stamp."""
    empty = [name for name, s in stamps.items() if s.size == 0]
    if empty:
        raise RecordingError(f"stream(s) {', '.join(sorted(empty))} have no messages")
    t0 = max(int(s[0]) for s in stamps.values())
    t1 = min(int(s[-1]) for s in stamps.values())
    if t1 < t0:
        first = max(stamps, key=lambda n: stamps[n][0])
        last = min(stamps, key=lambda n: stamps[n][-1])
        raise RecordingError(f"the streams never overlap in time: {last} ends before {first} starts")
    return t0, t1


def sort_stamps(stamps: np.ndarray) -> np.ndarray:
    """Order of messages by stamp (stable: equal stamps keep recording order)."""
    return np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")


@dataclass(frozen=True)
class Selection:
    """Which message(s) give the value at each grid time, and whether that is within tolerance.

    ``index`` (and for interpolation ``index_hi`` and ``weight`` of the later message)
    point into the stream's stamp-sorted arrays; ``stale`` marks frames beyond tolerance.
    """

    index: np.ndarray
    stale: np.ndarray
    index_hi: np.ndarray | None = None
    weight: np.ndarray | None = None


def select(stamps: np.ndarray, grid: np.ndarray, policy: str, tolerance_ns: int) -> Selection:
    """Pick messages for every grid time with ``policy`` (see the module doc). ``stamps`` must be sorted."""
    s = np.asarray(stamps, dtype=np.int64)
    g = np.asarray(grid, dtype=np.int64)
    if s.size == 0:
        raise RecordingError("cannot synchronise a stream without messages")
    if np.any(np.diff(s) < 0):
        raise ValueError("stamps must be sorted")
    after = np.searchsorted(s, g, side="right")  # first message strictly after each grid time
    before = np.clip(after - 1, 0, s.size - 1)  # latest at or before (clipped when none)
    has_before = after > 0
    if policy == "hold":
        age = g - s[before]
        return Selection(before, ~has_before | (age > tolerance_ns))
    if policy == "nearest":
        nxt = np.clip(after, 0, s.size - 1)
        d_before = np.where(has_before, g - s[before], np.iinfo(np.int64).max)
        d_after = np.where(after < s.size, s[nxt] - g, np.iinfo(np.int64).max)
        use_after = d_after < d_before
        idx = np.where(use_after, nxt, before)
        return Selection(idx, np.minimum(d_before, d_after) > tolerance_ns)
    if policy == "interpolate":
        exact = has_before & (s[before] == g)
        hi = np.clip(after, 0, s.size - 1)
        lo = before
        span = (s[hi] - s[lo]).astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(span > 0, (g - s[lo]) / span, 0.0)
        w = np.where(exact, 0.0, np.clip(w, 0.0, 1.0))
        hi = np.where(exact, lo, hi)
        missing = ~exact & (~has_before | (after >= s.size))
        stale = missing | (g - s[lo] > tolerance_ns) | (~exact & (s[hi] - g > tolerance_ns))
        return Selection(lo, stale, hi, w)
    raise ValueError(f"unknown sync policy {policy!r}; use one of {', '.join(POLICIES)}")


def take(values: np.ndarray, sel: Selection) -> np.ndarray:
    """Values ``(M, ...)`` of a stream (stamp-sorted) at the grid, by a selection."""
    v = np.asarray(values)
    if sel.index_hi is None or sel.weight is None:
        return v[sel.index]
    w = sel.weight.reshape((-1,) + (1,) * (v.ndim - 1))
    return v[sel.index] * (1.0 - w) + v[sel.index_hi] * w


def stale_runs(stale: np.ndarray) -> list[tuple[int, int]]:
    """Half-open ``(start, end)`` index ranges of consecutive stale frames."""
    runs = []
    k = 0
    n = stale.size
    while k < n:
        if stale[k]:
            j = k
            while j < n and stale[j]:
                j += 1
            runs.append((k, j))
            k = j
        else:
            k += 1
    return runs


"""The single pass: ingest a clean recording while its stamps are first read.

Ingest's plan (the frame grid, every stream's selection, the episodes) needs every stamp
of the recording, so the images are read in a second pass once it is made (see
:mod:`.recording`). Reading a recording costs about as much as everything else ingest does
(most of it decompressing chunks), so for a recording without flaws the second read is
avoided: while the first pass reads the stamps, this guesses the plan a clean recording
has (one episode from the first frame on; each frame takes the image nearest in time, or
the latest one for ``hold``; the grasp state from the gripper messages around it) and
writes that episode's images and shear as their messages go by.

The guess is only a shortcut. When the real plan is made, it is compared with the guess
(the grid's start, the message each frame took, the grasp state each shear step was
given); unless all agree, everything guessed is thrown away and the second pass runs, so
the output is the same bytes either way. A guess already seen to fail (a stale image, a
stamp out of order) is dropped at once. What a flawed recording costs is the work done
before its flaw showed.
"""

from __future__ import annotations

import bisect
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
import numpy as np

from tapvla_convert.config import RigConfig
from tapvla_convert.ingest.episode_files import ImageOut, Row, ShearTrack, check_size, image_row
from tapvla_convert.errors import TapvlaError
from tapvla_convert.sources.base import Message
from tapvla_convert.ingest.plan import Plan
from tapvla_convert.ingest.results import Timings
from tapvla_convert.ingest.streams import Series, Stream, grasp_stream_name
from tapvla_convert.ingest.sync import select, take_at
from tapvla_convert.tactile import ShearEstimator
from tapvla_convert.util.columns import Int64Column

#: Messages of an image stream kept before the grid's start is known (every stream has begun).
_EARLY = 64
#: Policies the guess can follow for an image stream (interpolation makes no sense for images).
IMAGE_POLICIES = ("nearest", "hold")
#: What makes the guess give up (the second pass meets the same message and names it): a project error, a
#: value the decoders refuse, or a damaged time past int64 (OverflowError, from the compact columns).
_GIVE_UP = (TapvlaError, ValueError, OverflowError)
_UNKNOWN = 2  # a frame's grasp state not guessed yet


@dataclass
class _Msg:
    stamp: int
    pos: int  # log-order position in its stream
    log_ns: int
    load: Callable[[], Message]


@dataclass
class _Decider:
    """Picks, frame by frame, the image each grid time takes, as that stream's messages arrive."""

    stream: Stream
    early: list[_Msg] = field(default_factory=list)
    prev: _Msg | None = None
    next_k: int = 0
    # Per frame: the position and stamp of the message it took (int64 buffers: a 10-minute
    # episode has 30,000 of them, as Python tuples 2 MB and thousands of heap objects).
    taken_pos: Int64Column = field(default_factory=Int64Column)
    taken_stamp: Int64Column = field(default_factory=Int64Column)
    last: tuple[int, tuple[Row, np.ndarray | None, str]] | None = None  # (position, (row, rgb, where)) of the image last decoded


class OnePass:
    """The guessed single-episode plan of a recording and the files it writes while the first pass reads."""

    def __init__(self, cfg: RigConfig, streams: list[Stream], series: dict[str, Series], paths: dict[str, Path],
                 recording: Path, spill: Path | None = None) -> None:
        self.cfg, self.series, self.recording = cfg, series, recording
        self.active = True
        self.names = [s.name for s in streams]
        self.first: dict[str, int] = {}
        self.t0: int | None = None
        self.deciders = {s.name: _Decider(s, taken_pos=Int64Column(spill), taken_stamp=Int64Column(spill))
                         for s in streams if s.image}
        hold = max(4, cfg.fps)  # frames the episode may still lose at its end (the streams stop at different times)
        self.outs = {name: ImageOut(paths[name], None, hold) for name in self.deciders}
        self.sizes: dict[str, tuple[tuple[int, int], int]] = {}
        self.grasp_name = grasp_stream_name(cfg)
        self.grasp_src = cfg.gripper.grasp_stream
        self.guessed = bytearray()  # per frame: its guessed grasp state, 0 / 1, or _UNKNOWN
        self.final: np.ndarray | None = None  # the plan's grasp states, once made
        self.tracks = {t.name: ShearTrack(ShearEstimator.from_config(t, cfg.gripper), self.time_of, self.grasped, spill=spill)
                       for t in cfg.tactile}
        self.spent = {"decode": 0.0, "flow": 0.0, "write": 0.0}

    @staticmethod
    def eligible(cfg: RigConfig, streams: list[Stream]) -> bool:
        """Whether a clean recording of this rig is one episode the guess can follow."""
        return cfg.split is None and all(s.source.policy in IMAGE_POLICIES for s in streams if s.image)

    # ------------------------------------------------------------------ feeding

    def time_of(self, k: int) -> int:
        assert self.t0 is not None
        return self.t0 + (k * 1_000_000_000) // self.cfg.fps

    def seen(self, name: str, stamp: int) -> None:
        """A message of any stream: the grid starts once every stream has one."""
        if not self.active or name in self.first:
            return
        self.first[name] = stamp
        if len(self.first) == len(self.names):
            start = self.cfg.sync.start
            self.t0 = min(self.first.values()) if start == "first_message" else max(self.first.values())
            for d in self.deciders.values():
                early, d.early = d.early, []
                for m in early:
                    self._feed(d, m)

    def image(self, name: str, stamp: int, log_ns: int, pos: int, load: Callable[[], Message] | None) -> None:
        """An image message (not decoded yet): decide the frames it closes."""
        if not self.active:
            return
        if load is None:
            return self.drop()
        m = _Msg(stamp, pos, log_ns, load)
        d = self.deciders[name]
        if self.t0 is None:
            d.early.append(m)
            if len(d.early) > _EARLY:
                self.drop()
            return
        self._feed(d, m)

    def _feed(self, d: _Decider, m: _Msg) -> None:
        if not self.active:
            return
        if d.prev is not None and m.stamp <= d.prev.stamp:
            return self.drop()  # out of order or a repeated stamp: the plan sorts and drops, the guess does not
        while self.active and self.time_of(d.next_k) < m.stamp:
            self._decide(d, m)
        d.prev = m

    def _decide(self, d: _Decider, after: _Msg | None) -> None:
        """Frame ``d.next_k`` takes ``d.prev`` (at or before its time) or ``after`` (the first message later)."""
        g = self.time_of(d.next_k)
        src = d.stream.source
        tol = int(round(src.tolerance_s * 1e9))
        before = d.prev
        if src.policy == "hold":
            pick = before
        elif before is None:
            pick = after
        elif after is None:
            pick = before
        else:
            pick = after if after.stamp - g < g - before.stamp else before
        if pick is None or abs(g - pick.stamp) > tol:
            return self.drop()  # a stale frame: the plan drops or splits there
        try:
            self._use(d, d.next_k, pick)
        except _GIVE_UP:
            return self.drop()  # the second pass meets it again if the plan uses that image, and says so
        d.taken_pos.append(pick.pos)
        d.taken_stamp.append(pick.stamp)
        d.next_k += 1

    def _use(self, d: _Decider, k: int, m: _Msg) -> None:
        kind, name = d.stream.name.split(":", 1)
        if d.last is not None and d.last[0] == m.pos:
            row, rgb, where = d.last[1]
        else:
            t = time.perf_counter()
            msg = m.load()
            where = f"{self.recording} topic {msg.topic} at log time {msg.log_ns}"
            row, rgb, size = image_row(msg, kind, m.stamp, where)
            assert self.t0 is not None
            check_size(self.sizes, d.stream.name, size, m.log_ns, where, self.t0)
            d.last = (m.pos, (row, rgb, where))
            self.spent["decode"] += time.perf_counter() - t
        t = time.perf_counter()
        self.outs[d.stream.name].put(k, row)
        self.spent["write"] += time.perf_counter() - t
        if kind == "tactile":
            t = time.perf_counter()
            self.tracks[name].add(k, rgb, where)
            self.tracks[name].advance()
            self.spent["flow"] += time.perf_counter() - t

    def small(self) -> None:
        """A gripper message arrived: frames waiting for their grasp state may go on."""
        if not self.active:
            return
        t = time.perf_counter()
        try:
            for track in self.tracks.values():
                track.advance()
        except _GIVE_UP:
            self.drop()
        self.spent["flow"] += time.perf_counter() - t

    def grasped(self, k: int) -> bool | None:
        """Frame ``k``'s grasp state: the plan's once made, else guessed from the gripper messages around it."""
        if not self.active:
            return None  # given up: the tracks stop
        if self.final is not None:
            return bool(self.final[k]) if k < self.final.size else None
        if k < len(self.guessed) and self.guessed[k] != _UNKNOWN:
            return bool(self.guessed[k])
        ser = self.series[self.grasp_name]
        st = ser.stamps
        g = self.time_of(k)
        if len(st) < 2 or st[-2] <= g:
            return None  # fewer than two messages after it: interpolation and corners need them
        i = bisect.bisect_right(st, g)
        lo, hi = max(0, i - 3), min(len(st), i + 3)  # the messages take_at reads, and one more on each side
        stamps = st.slice(lo, hi)
        if np.any(np.diff(stamps) <= 0):
            self.drop()
            return None
        values = ser.values.rows(lo, hi)
        grid = np.asarray([g], dtype=np.int64)
        sel = select(stamps, grid, self.grasp_src.policy, int(round(self.grasp_src.tolerance_s * 1e9)))
        if sel.stale[0] or not np.isfinite(values).all():
            self.drop()
            return None
        state = bool(self.cfg.gripper.grasped.grasped(take_at(stamps, values, grid, sel, self.grasp_src.policy))[0])
        if k >= len(self.guessed):
            self.guessed.extend(bytes([_UNKNOWN]) * (k + 1 - len(self.guessed)))
        self.guessed[k] = state
        return state

    # ------------------------------------------------------------------ the end

    def drop(self) -> None:
        """Give the guess up: its files are deleted and the second pass will run."""
        if not self.active:
            return
        self.active = False
        self.abort()

    def abort(self) -> None:
        """Delete the files begun, and the folders made for them if nothing else is in them."""
        for out in self.outs.values():
            out.abort()
            folder = out.path.parent
            for d in (folder, folder.parent):
                try:
                    d.rmdir()
                except OSError:
                    pass  # not empty (another stream's file, an earlier ingest's episode) or gone

    def finish(self, plan: Plan, grasped: np.ndarray, timings: Timings) -> bool:
        """Compare the guess with the plan; ``True``: its files (``outs``, ``tracks``) hold the episode."""
        try:
            ok = self.active and self._agrees(plan, grasped)
        finally:
            timings.decode += self.spent["decode"]
            timings.flow += self.spent["flow"]
            timings.write += self.spent["write"]
        if not ok:
            self.drop()
        return ok

    def _agrees(self, plan: Plan, grasped: np.ndarray) -> bool:
        if len(plan.segments) != 1 or self.t0 is None or int(plan.grid[0]) != self.t0:
            return False
        seg = plan.segments[0]
        n = int(seg.size)
        if int(seg[0]) != 0 or int(seg[-1]) != n - 1:
            return False  # frames dropped inside it, or at its start
        if any(bool(v[:n].any()) for v in plan.invalid.values()):
            return False
        try:
            for name, d in self.deciders.items():
                while self.active and d.next_k < n:
                    self._decide(d, None)  # the last frames: no later message, the latest is the nearest
                if not self.active:
                    return False
                o, sel = plan.ordered[name], plan.selections[name]
                idx = sel.index[:n]
                if len(d.taken_pos) < n or not (np.array_equal(d.taken_pos.slice(0, n), o.order[idx])
                                                and np.array_equal(d.taken_stamp.slice(0, n), o.stamps[idx])):
                    return False
            t = time.perf_counter()
            self.final = np.asarray(grasped[seg], dtype=bool)
            for track in self.tracks.values():
                track.advance()
                if track.next < n or track.used[:n] != self.final[:n].tolist():
                    return False
            self.spent["flow"] += time.perf_counter() - t
        except _GIVE_UP:
            return False
        return all(out.written <= n for out in self.outs.values())

    def files(self) -> tuple[dict[tuple[str, int], ImageOut], dict[tuple[str, int], ShearTrack]]:
        """The episode's image writers and shear tracks, keyed as the two-pass ingest keys them (episode 0)."""
        return {(name, 0): out for name, out in self.outs.items()}, {(name, 0): tr for name, tr in self.tracks.items()}


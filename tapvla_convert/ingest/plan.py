"""The plan of a recording: the frame grid at the dataset fps, each stream's selection on it, the
stale and silent frames dealt with by the config's policies, and the kept frames cut into episodes.
Made from the stamps (and small streams' values) of the first pass; no image is decoded here."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tapvla_convert.config import RigConfig
from tapvla_convert.errors import RecordingError
from tapvla_convert.ingest.streams import Series, Stream, grasp_stream_name, ordered_stream, streams_of
from tapvla_convert.ingest.sync import Ordered, Selection, common_span, frame_grid, select, take_at
from tapvla_convert.tactile.settle import MAX_WINDOW_S, change_frames, width_steady_time


@dataclass
class Plan:
    """The frame grid, each stream's selection, and the kept frames cut into episodes."""

    grid: np.ndarray
    selections: dict[str, Selection]
    segments: list[np.ndarray]  # grid indices of each episode's frames
    nexts: list[np.ndarray]  # grid index of the next kept frame of each (the action's target state)
    dropped: dict[str, int]
    values: dict[str, np.ndarray]
    small: dict[str, tuple[np.ndarray, np.ndarray]]  # stamp-sorted (stamps, values) of the non-image streams
    ordered: dict[str, Ordered]  # every stream's usable messages in stamp order
    invalid: dict[str, np.ndarray]  # per tactile sensor with silent_policy invalid: its silent grid frames
    issues: dict[str, int]  # flaws found and dealt with: reason -> count

    def value_at(self, cfg: RigConfig, name: str, stamps: np.ndarray) -> np.ndarray:
        """A small stream's value at arbitrary stamps (e.g. the joints when a camera image was taken)."""
        src = {s.name: s.source for s in streams_of(cfg)}[name]
        st, values = self.small[name]
        sel = select(st, stamps, src.policy, int(round(src.tolerance_s * 1e9)))
        return take_at(st, values, stamps, sel, src.policy)

    def episode_sizes(self, recording_id: str) -> list[tuple[str, int]]:
        return [(episode_id(recording_id, j, len(self.segments)), int(seg.size)) for j, seg in enumerate(self.segments)]


def episode_id(recording_id: str, index: int, count: int) -> str:
    return recording_id if count == 1 else f"{recording_id}-s{index:02d}"


def make_plan(cfg: RigConfig, streams: list[Stream], series: dict[str, Series], markers: list[int], path: Path) -> Plan:
    issues: dict[str, int] = {}
    ordered = {s.name: ordered_stream(s, series[s.name], cfg, path, issues) for s in streams}
    try:
        t0, t1 = common_span({name: o.stamps for name, o in ordered.items()})
    except RecordingError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    if cfg.sync.start == "first_message":
        # The grid starts at the first message of any stream; frames before every stream is
        # present are stale and get sync.stale_policy like any other stale frame.
        t0 = min(int(o.stamps[0]) for o in ordered.values())
    for s in streams:
        o = ordered[s.name]
        if o.invalid:
            assert o.first_invalid_ns is not None
            issues[f"{s.name}: NaN or infinite values (messages set aside, first at {(o.first_invalid_ns - t0) / 1e9:.3f} s)"] = o.invalid
    grid = frame_grid(t0, t1, cfg.fps)
    selections: dict[str, Selection] = {}
    stale_any = np.zeros(grid.size, dtype=bool)  # frames dropped (sync.stale_policy)
    silent_cut = np.zeros(grid.size, dtype=bool)  # frames dropped, episode split (a tactile silent_policy split)
    invalid: dict[str, np.ndarray] = {}
    dropped: dict[str, int] = {}
    silent = {f"tactile:{t.name}": t.silent_policy for t in cfg.tactile}
    for s in streams:
        stamps = ordered[s.name].stamps
        sel = select(stamps, grid, s.source.policy, int(round(s.source.tolerance_s * 1e9)))
        rule = silent.get(s.name)
        if rule == "hold" and sel.stale.any():
            last = select(stamps, grid, "hold", np.iinfo(np.int64).max)
            held = sel.stale & ~last.stale
            issues[f"{s.name}: silent, last image held"] = int(held.sum())
            sel = Selection(np.where(held, last.index, sel.index), sel.stale & last.stale)
        elif rule == "invalid":
            invalid[s.name.split(":", 1)[1]] = sel.stale
            if sel.stale.any():
                issues[f"{s.name}: silent, frames marked invalid (tactile_valid false)"] = int(sel.stale.sum())
            sel = Selection(sel.index, np.zeros(grid.size, dtype=bool))
        selections[s.name] = sel
        if sel.stale.any():
            dropped[f"stale {s.name}"] = int(sel.stale.sum())
        if rule == "split":
            silent_cut |= sel.stale
        else:
            stale_any |= sel.stale
    if stale_any.any() and cfg.sync.stale_policy == "fail":
        k = int(np.argmax(stale_any))
        bad = [s.name for s in streams if selections[s.name].stale[k] and silent.get(s.name) != "split"]
        raise RecordingError(f"{path}: at {(grid[k] - t0) / 1e9:.3f} s (frame {k}) stream(s) {', '.join(bad)} are stale "
                             "beyond their tolerance (sync.stale_policy: fail)")
    values: dict[str, np.ndarray] = {}
    small: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for s in streams:
        if not s.image:
            o = ordered[s.name]
            small[s.name] = (o.stamps, series[s.name].values.array()[o.order])
            values[s.name] = take_at(*small[s.name], grid, selections[s.name], s.source.policy)
    # Cut into episodes: stale frames are dropped (and, with split, end an episode); markers split too.
    keep = ~(stale_any | silent_cut)
    cut = np.zeros(grid.size, dtype=bool)
    splitting = silent_cut | (stale_any if cfg.sync.stale_policy == "split" else False)
    cut[1:] |= splitting[:-1] & ~splitting[1:]
    for m in markers:
        k = int(np.searchsorted(grid, m))
        if 0 < k < grid.size:
            cut[k] = True
    kept = np.flatnonzero(keep)
    segments = [seg for seg in np.split(kept, np.flatnonzero(cut[kept][1:]) + 1) if seg.size]
    nexts = [np.append(seg[1:], seg[-1]) for seg in segments]
    if cfg.action.joints == "delta_next":
        # The last frame of an episode has no next state: it lends its state to the one before, then goes.
        short = sum(1 for seg in segments if seg.size < 2)
        if short:
            dropped["episode shorter than 2 frames"] = short
        nexts = [seg[1:] for seg in segments if seg.size >= 2]
        segments = [seg[:-1] for seg in segments if seg.size >= 2]
        if segments:
            dropped["last frame (no next state for the action)"] = len(segments)
    # Too short to train on (a policy predicts a chunk of actions): refused, the others go on.
    n_min = cfg.sync.min_episode_frames
    refused = [(seg, nxt) for seg, nxt in zip(segments, nexts) if seg.size < n_min]
    for seg, _ in refused:
        issues[f"episode at {(grid[seg[0]] - t0) / 1e9:.3f}-{(grid[seg[-1]] - t0) / 1e9:.3f} s refused: "
               f"{seg.size} frames < sync.min_episode_frames {n_min}"] = int(seg.size)
    if refused:
        dropped[f"episode shorter than {n_min} frames (sync.min_episode_frames)"] = sum(int(seg.size) for seg, _ in refused)
        nexts = [nxt for seg, nxt in zip(segments, nexts) if seg.size >= n_min]
        segments = [seg for seg in segments if seg.size >= n_min]
    if not segments:
        why = ", ".join(f"{k}: {v}" for k, v in sorted(dropped.items())) or "empty grid"
        raise RecordingError(f"{path}: no episode of at least {n_min} frames (sync.min_episode_frames) has every stream "
                             f"within tolerance ({why})")
    return Plan(grid, selections, segments, nexts, dropped, values, small, ordered, invalid, issues)


def episode_warnings(cfg: RigConfig, plan: Plan, eids: list[str]) -> dict[str, list[str]]:
    """What an episode's user should know though nothing was dropped: a grasp that never happens,
    a settle time shorter than the gripper takes to come to rest."""
    grasped = grasped_states(cfg, plan)
    rule = cfg.gripper.grasped
    out: dict[str, list[str]] = {}
    for eid, seg in zip(eids, plan.segments):
        if not grasped[seg].any():
            out[eid] = [f"no grasp: the gripper never closed (gripper.grasped: {rule.source} {rule.when} {rule.threshold:g}), "
                        "so the tactile base was never reset"]
        late = _width_settle_warning(cfg, plan, seg, grasped[seg])
        if late:
            out.setdefault(eid, []).append(late)
    return out


def width_settle_delays(plan: Plan, seg: np.ndarray, grasped: np.ndarray) -> list[tuple[float, float]]:
    """``(change time, delay)`` in seconds from the episode's start, per grasp change of an episode
    whose width is recorded: how long after the change (the frame the grasp state flips) the
    gripper width came to rest (``tactile/settle.py``). Changes whose width never settled before
    the next change are left out."""
    if "gripper.width" not in plan.small:
        return []
    stamps, values = plan.small["gripper.width"]
    grid = plan.grid[seg]
    t0 = int(grid[0])
    t = (stamps - t0) / 1e9
    times = (grid - t0) / 1e9
    changes = change_frames(grasped)
    out = []
    for i, k in enumerate(changes):
        end = times[changes[i + 1]] if i + 1 < changes.size else times[-1]
        steady = width_steady_time(t, values, times[k], min(end, times[k] + MAX_WINDOW_S))
        if steady is not None:
            out.append((float(times[k]), max(steady - float(times[k]), 0.0)))
    return out


def _width_settle_warning(cfg: RigConfig, plan: Plan, seg: np.ndarray, grasped: np.ndarray) -> str | None:
    delays = width_settle_delays(plan, seg, grasped)
    if not delays:
        return None
    at, longest = max(delays, key=lambda d: d[1])
    settle = cfg.gripper.settle_s
    if longest <= settle:
        return None
    need = np.ceil(longest * cfg.fps - 1e-6) / cfg.fps
    return (f"settle: the gripper width comes to rest {longest:.2f} s after the grasp change at {at:.2f} s, but "
            f"gripper.settle_s is {settle:g} s: the base image is taken while the fingers still move, the squeeze stays in "
            f"the shear; set settle_s to at least {need:g} (`tapvla check -w WORKSPACE` measures it on the gels too)")


def grasped_states(cfg: RigConfig, plan: Plan) -> np.ndarray:
    rule = cfg.gripper.grasped
    return rule.grasped(plan.values[grasp_stream_name(cfg)])


def image_stamps_of(plan: Plan, image_streams: list[Stream]) -> dict[str, np.ndarray]:
    """Per camera / gel: the stamp of the image each grid frame takes."""
    return {s.name.split(":", 1)[1]: plan.ordered[s.name].stamps[plan.selections[s.name].index] for s in image_streams}

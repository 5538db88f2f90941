"""The tactile signal: shear field, pooling, grey conversion and the base-image reset."""

from __future__ import annotations

import sys
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tapvla_convert.config import FlowParams, GraspRule, GripperConfig, StreamSource, TactileConfig
from tapvla_convert.errors import ConfigError
from tapvla_convert.geometry.sensor import SensorPlane, mean_pool, pool_cells
from tapvla_convert.synth.contact import ContactLoad, Loads, dense_displacement_px, displacement_px
from tapvla_convert.synth.gel import GelAppearance, render_gel
from tapvla_convert.tactile import (
    BaseTracker,
    ShearEstimator,
    ShearStep,
    detect_markers,
    pooled_shear,
    sample_field,
    shear_field,
    to_gray,
    track_markers,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))

from realdata import real_file  # noqa: E402

W, H = 320, 240
M_PER_PX = 5.8e-5  # GelSight Mini: 18.6 mm over 320 px
PLANE = SensorPlane(W, H, M_PER_PX)  # u = +x, v = -y
ROWS, COLS = 6, 8
REAL_AVI = "gelsight_mini_press_shear_twist.avi"  # in the real-data folder (tests/realdata.py)
MS = 1_000_000  # ns


def px(value: float) -> float:
    """Pixels -> sensor metres, to write loads in image units."""
    return value * M_PER_PX


@lru_cache(maxsize=32)
def gel_pair(load: Loads, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(base grey, loaded grey, exact pooled displacement) for a varied gel look, with sensor noise."""
    rng = np.random.default_rng(seed)
    app = GelAppearance.varied(rng)
    base = to_gray(render_gel(app, W, H, None, rng), "bgr")
    field = (lambda uv: displacement_px(load, PLANE, uv)) if load else None
    current = to_gray(render_gel(app, W, H, field, rng), "bgr")
    return base, current, mean_pool(dense_displacement_px(load, PLANE), ROWS, COLS)


def pooled_epe(load: Loads, flow: FlowParams, seeds: tuple[int, ...] = (1, 2)) -> np.ndarray:
    errs = []
    for seed in seeds:
        base, current, truth = gel_pair(load, seed)
        errs.append(np.linalg.norm(pooled_shear(base, current, flow, ROWS, COLS) - truth, axis=-1).ravel())
    return np.concatenate(errs)


HALF = FlowParams(method="farneback_half", scale=0.5, winsize=15)
SHEAR = ContactLoad(shear_m=(px(3.0), px(-2.0)))
TWIST = ContactLoad(twist_rad=0.08)
COMBINED = ContactLoad(shear_m=(px(3.0), px(1.5)), twist_rad=0.05, squeeze=0.02)
OFF_CENTRE = ContactLoad(centre_m=(0.004, -0.003), radius_m=0.003, shear_m=(px(-3.0), px(3.0)))


# --- shear field against the synthetic gel's exact displacement ------------------------


@pytest.mark.parametrize("name, load", [("shear", SHEAR), ("twist", TWIST), ("combined", COMBINED), ("off-centre", OFF_CENTRE)])
def test_default_flow_recovers_the_pooled_ground_truth(name: str, load: ContactLoad) -> None:
    """The default (quarter resolution, for the online budget) within 0.15 px on these strong loads (a
    0.08 rad twist is the worst, ~0.12); half resolution, the more accurate option, within 0.1 px."""
    for label, flow, bound in (("default", FlowParams(), 0.15), ("farneback_half w15", HALF, 0.1)):
        epe = pooled_epe(load, flow)
        print(f"{name}, {label}: pooled EPE mean {epe.mean():.3f} px, p95 {np.percentile(epe, 95):.3f} px")
        assert epe.mean() < bound
        assert np.percentile(epe, 95) < 0.4


def test_no_load_gives_almost_no_shear() -> None:
    base, current, truth = gel_pair((), 3)
    assert np.all(truth == 0.0)
    # Only the sensor noise differs: the default's quarter-size images leave up to ~0.1 px of it, half size half that.
    assert np.abs(pooled_shear(base, current, FlowParams(), ROWS, COLS)).max() < 0.12
    assert np.abs(pooled_shear(base, current, HALF, ROWS, COLS)).max() < 0.05
    # The very same image is exactly zero (Farneback alone returns up to ~0.1 px there).
    assert not np.any(shear_field(base, base.copy(), FlowParams()))


def _shifted(img: np.ndarray, du: float, dv: float) -> np.ndarray:
    """The image content moved by (du, dv) pixels (right, down)."""
    m = np.float32([[1, 0, du], [0, 1, dv]])
    return cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("flow", [FlowParams(), FlowParams(method="farneback_half", scale=0.5, winsize=15), FlowParams(method="dis")])
def test_direction_convention_u_columns_v_rows_positive_right_down(flow: FlowParams) -> None:
    base = gel_pair((), 4)[0]
    field = shear_field(base, _shifted(base, 2.5, -1.5), flow)  # right and up
    inner = field[40:-40, 40:-40].reshape(-1, 2).mean(axis=0)
    assert inner == pytest.approx([2.5, -1.5], abs=0.15)
    # Through the sensor plane: shear along sensor -y is image down (v = -y) on the rendered gel.
    down = ContactLoad(shear_m=(0.0, px(-3.0)))
    b, c, _ = gel_pair(down, 5)
    centre = pooled_shear(b, c, flow, ROWS, COLS)[2:4, 3:5].reshape(-1, 2)
    assert np.all(centre[:, 1] > 2.0) and np.all(np.abs(centre[:, 0]) < 0.3)


def test_half_resolution_and_dis_run_and_are_reasonably_accurate() -> None:
    half = HALF
    dis = FlowParams(method="dis", dis_preset="medium")
    for name, flow, bound in (("farneback_half w15", half, 0.1), ("dis medium", dis, 0.35), ("dis ultrafast", replace(dis, dis_preset="ultrafast"), 0.35)):
        for load in (SHEAR, COMBINED):
            epe = pooled_epe(load, flow)
            print(f"{name}: pooled EPE mean {epe.mean():.3f} p95 {np.percentile(epe, 95):.3f} px")
            assert epe.mean() < bound
    base, current, _ = gel_pair(SHEAR, 1)
    field = shear_field(base, current, half)
    assert field.shape == (H, W, 2) and field.dtype == np.float32
    # farneback_half is farneback at scale 0.5, whatever scale the params carry.
    assert np.array_equal(field, shear_field(base, current, replace(half, method="farneback")))
    assert np.array_equal(field, shear_field(base, current, replace(half, scale=1.0)))


def test_reduced_scale_rescales_the_vectors_to_full_size_pixels() -> None:
    base = gel_pair((), 6)[0]
    moved = _shifted(base, 3.0, 2.0)
    for scale in (0.5, 0.3):  # 0.3: 96 x 72, the size ratio is exactly 1 / 0.3 per axis
        field = shear_field(base, moved, FlowParams(scale=scale, winsize=15))
        assert field.shape == (H, W, 2)
        assert field[50:-50, 50:-50].reshape(-1, 2).mean(axis=0) == pytest.approx([3.0, 2.0], abs=0.2)


def test_shear_field_refuses_bad_inputs() -> None:
    g = np.zeros((H, W), np.uint8)
    with pytest.raises(ValueError, match="differ in size"):
        shear_field(g, np.zeros((H, W + 1), np.uint8), FlowParams())
    with pytest.raises(ValueError, match="to_gray"):
        shear_field(np.zeros((H, W, 3), np.uint8), g, FlowParams())
    with pytest.raises(ValueError, match="uint8"):
        shear_field(g.astype(np.float32), g, FlowParams())
    with pytest.raises(ConfigError, match="method"):
        shear_field(g, g, FlowParams(method="horn_schunck"))
    with pytest.raises(ConfigError, match="scale"):
        shear_field(g, g, FlowParams(scale=1.5))
    with pytest.raises(ConfigError, match="preset"):
        shear_field(g, g + 1, FlowParams(method="dis", dis_preset="slow"))


def test_pooled_shear_shape_and_partial_cells() -> None:
    base, current, _ = gel_pair(SHEAR, 1)
    flow = FlowParams()
    pooled = pooled_shear(base, current, flow, ROWS, COLS)
    assert pooled.shape == (ROWS, COLS, 2) and pooled.dtype == np.float32
    # Pooled straight from the small field (one matrix per axis): the mean of the upsampled dense field (to the
    # float32 rounding of OpenCV's block mean over the dense field: 2e-6 px over one 320x240 cell).
    for f in (flow, HALF, FlowParams(scale=0.3), FlowParams(method="dis")):
        for rows, cols in ((ROWS, COLS), (7, 9), (1, 1)):
            dense = mean_pool(shear_field(base, current, f), rows, cols)
            np.testing.assert_allclose(pooled_shear(base, current, f, rows, cols), dense, rtol=0, atol=1e-5)
    crop_b, crop_c = base[:233, :301], current[:233, :301]  # sizes the scale does not divide
    np.testing.assert_allclose(pooled_shear(crop_b, crop_c, flow, ROWS, COLS),
                               mean_pool(shear_field(crop_b, crop_c, flow), ROWS, COLS), rtol=0, atol=1e-5)
    odd = pooled_shear(base, current, flow, 7, 9)  # 240 / 7, 320 / 9: cells differ by a pixel
    assert odd.shape == (7, 9, 2)
    field = shear_field(base, current, flow)
    re, ce = pool_cells(H, 7), pool_cells(W, 9)
    assert odd[6, 8] == pytest.approx(field[re[6]:, ce[8]:].reshape(-1, 2).mean(axis=0), abs=1e-5)


def test_shear_field_is_deterministic() -> None:
    base, current, _ = gel_pair(COMBINED, 1)
    for flow in (FlowParams(), FlowParams(method="farneback_half", scale=0.5, winsize=15), FlowParams(method="dis")):
        a = shear_field(base, current, flow)
        b = shear_field(base.copy(), current.copy(), flow)
        assert a.tobytes() == b.tobytes()


# --- grey conversion -----------------------------------------------------------------


def test_to_gray_reads_rgb_bgr_and_grey() -> None:
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 255  # pure red in RGB order
    bgr = rgb[..., ::-1].copy()
    red = to_gray(rgb)  # the default: RGB, as images are after decoding
    assert red.shape == (4, 5) and red.dtype == np.uint8
    assert np.all(red == 76)  # 0.299 * 255
    assert np.array_equal(to_gray(bgr, "bgr"), red)
    assert np.all(to_gray(bgr, "rgb") == 29)  # read in the wrong order: blue, 0.114 * 255
    grey = np.arange(20, dtype=np.uint8).reshape(4, 5)
    assert to_gray(grey) is grey  # contiguous grey passes through
    assert np.array_equal(to_gray(grey[..., None]), grey)
    assert np.array_equal(to_gray(np.dstack([rgb, np.full((4, 5), 7, np.uint8)])), red)  # RGBA
    assert np.array_equal(to_gray(grey.astype(np.uint16) << 8), grey)
    assert np.array_equal(to_gray(cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)), grey)
    with pytest.raises(ValueError, match="uint8"):
        to_gray(grey.astype(np.float32))
    with pytest.raises(ValueError, match="shape"):
        to_gray(np.zeros((4, 5, 2), np.uint8))
    with pytest.raises(ValueError, match="channel_order"):
        to_gray(rgb, "rgba")


# --- base-image reset ----------------------------------------------------------------


def reset_indices(tracker: BaseTracker, times_ns: list[int], grasped: list[bool]) -> list[int]:
    out = []
    for i, (t, g) in enumerate(zip(times_ns, grasped, strict=True)):
        _, reset = tracker.update(t, np.full((2, 2), i, np.uint8), g)
        if reset:
            out.append(i)
    return out


def states(text: str) -> list[bool]:
    return [c == "G" for c in text]  # "G" grasped, "." released


def test_first_frame_becomes_the_base() -> None:
    tracker = BaseTracker(0.5)
    assert tracker.base is None and tracker.pending_reset_ns is None
    img = np.full((3, 4), 9, np.uint8)
    base, reset = tracker.update(1_000, img, True)  # grasped already: no change, just the first base
    assert reset and np.array_equal(base, img) and tracker.base_t_ns == 1_000
    img[:] = 0  # the caller reuses its buffer
    assert np.all(tracker.base == 9) and not tracker.base.flags.writeable
    base2, reset2 = tracker.update(2_000, img, True)
    assert not reset2 and base2 is base
    assert tracker.pending_reset_ns is None


def test_settle_zero_resets_at_each_change() -> None:
    times = [i * 40 * MS for i in range(10)]
    assert reset_indices(BaseTracker(0.0), times, states("..GGG..G.G")) == [0, 2, 5, 7, 8, 9]


def test_reset_is_the_first_frame_at_or_after_change_plus_settle() -> None:
    times = [i * 50 * MS for i in range(10)]  # 20 Hz
    # grasp at index 2 (100 ms), settle 100 ms -> due 200 ms = index 4 exactly
    assert reset_indices(BaseTracker(0.1), times, states("..GGGGGGGG")) == [0, 4]
    # settle 120 ms -> due 220 ms -> index 5 (250 ms); release at 7 (350 ms) -> due 470 -> index 10: beyond the data
    assert reset_indices(BaseTracker(0.12), times, states("..GGGGG...")) == [0, 5]
    # irregular times: the reset takes the first frame at or after the due time
    irregular = [0, 40 * MS, 95 * MS, 130 * MS, 199 * MS, 200 * MS, 260 * MS]
    assert reset_indices(BaseTracker(0.1), irregular, states(".GGGGGG")) == [0, 4]  # change at 40 ms, due 140: 199 ms
    assert reset_indices(BaseTracker(0.16), irregular, states(".GGGGGG")) == [0, 5]  # due 200 ms: exactly index 5


def test_flapping_state_reschedules_from_the_latest_change() -> None:
    times = [i * 50 * MS for i in range(12)]
    tracker = BaseTracker(0.1)
    # changes at 100, 150 and 200 ms -> due 100 ms after the latest, 300 ms: index 6
    assert reset_indices(tracker, times, states("..G.GGGGGGGG")) == [0, 6]
    # flapping back to the old state still resets once it has settled (changes at 100, 150 -> due 250: index 5)
    assert reset_indices(BaseTracker(0.1), times, states("..G.........")) == [0, 5]
    # a change exactly at the due time of the previous one re-schedules instead of resetting
    assert reset_indices(BaseTracker(0.1), times, states("..GG.......G")) == [0, 6]


def test_tracker_pending_reset_time_and_base_between_resets() -> None:
    tracker = BaseTracker(0.1)
    frames = [np.full((2, 2), i, np.uint8) for i in range(6)]
    tracker.update(0, frames[0], False)
    tracker.update(50 * MS, frames[1], True)
    assert tracker.pending_reset_ns == 150 * MS
    base, reset = tracker.update(100 * MS, frames[2], True)
    assert not reset and np.all(base == 0)  # still the first frame until the grasp settles
    base, reset = tracker.update(150 * MS, frames[3], True)
    assert reset and np.all(base == 3) and tracker.base_t_ns == 150 * MS and tracker.pending_reset_ns is None
    base, reset = tracker.update(150 * MS, frames[4], True)  # equal time stamps are allowed
    assert not reset and np.all(base == 3)
    tracker.clear()
    assert tracker.update(10 * MS, frames[5], True)[1]  # a new episode starts with a new base


def test_tracker_refuses_bad_times_and_settle() -> None:
    tracker = BaseTracker()
    tracker.update(np.int64(100), np.zeros((2, 2), np.uint8), False)  # numpy integers are fine
    with pytest.raises(ValueError, match="time order"):
        tracker.update(99, np.zeros((2, 2), np.uint8), False)
    with pytest.raises(TypeError):
        tracker.update(101.5, np.zeros((2, 2), np.uint8), False)  # type: ignore[arg-type]
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="settle"):
            BaseTracker(bad)


def _expected_resets(times: list[int], grasped: list[bool], settle_ns: int) -> list[int]:
    """The rule written out independently: the first frame, and for each change the first frame
    at or after ``t_change + settle`` when no further change comes before (or at) it."""
    changes = [i for i in range(1, len(grasped)) if grasped[i] != grasped[i - 1]]
    out = [0]
    for k, c in enumerate(changes):
        nxt = changes[k + 1] if k + 1 < len(changes) else len(times)
        due = next((i for i in range(c, len(times)) if times[i] >= times[c] + settle_ns), None)
        if due is not None and due < nxt:
            out.append(due)
    return out


@settings(max_examples=200, deadline=None)
@given(
    steps=st.lists(st.tuples(st.integers(0, 80), st.booleans()), min_size=1, max_size=40),
    settle_ms=st.sampled_from([0, 40, 50, 100, 170]),
)
def test_reset_rule_matches_its_written_form(steps: list[tuple[int, bool]], settle_ms: int) -> None:
    times = list(np.cumsum([dt for dt, _ in steps]) * MS)
    grasped = [g for _, g in steps]
    assert reset_indices(BaseTracker(settle_ms / 1000), [int(t) for t in times], grasped) == _expected_resets(
        [int(t) for t in times], grasped, settle_ms * MS
    )


# --- one sensor end to end -----------------------------------------------------------


def _sensor(flow: FlowParams = FlowParams()) -> tuple[TactileConfig, GripperConfig]:
    stream = StreamSource("/gelsight_left/image_raw", "sensor_msgs/msg/Image")
    sensor = TactileConfig("left", stream, "panda_leftfinger", (0.0, 0.0, 0.045), (0.0, 0.0, 0.0, 1.0), W, H, M_PER_PX, flow=flow)
    gripper = GripperConfig(GraspRule("width", 0.07, "below"), width=StreamSource("/joint_states", "sensor_msgs/msg/JointState"), settle_s=0.08)
    return sensor, gripper


def _episode() -> list[tuple[int, np.ndarray, bool]]:
    """25 Hz: free gel, grasp (squeeze) at frame 2, then a growing external shear."""
    rng = np.random.default_rng(11)
    app = GelAppearance.varied(rng)
    squeeze = ContactLoad(squeeze=0.03)
    out = []
    for i in range(8):
        load: tuple[ContactLoad, ...] = ()
        if i >= 2:
            load = (squeeze, ContactLoad(shear_m=(px(0.8 * max(0, i - 4)), 0.0)))
        fld = (lambda uv, ld=load: displacement_px(ld, PLANE, uv)) if load else None
        bgr = render_gel(app, W, H, fld, rng)
        out.append((i * 40 * MS, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), i >= 2))
    return out


def test_shear_estimator_measures_from_the_settled_grasp() -> None:
    est = ShearEstimator.from_config(*_sensor())
    steps = [est.step(t, img, g) for t, img, g in _episode()]
    assert all(isinstance(s, ShearStep) for s in steps)
    # first frame, then the grasp change at frame 2 (80 ms) settles at 160 ms = frame 4
    assert [i for i, s in enumerate(steps) if s.reset] == [0, 4]
    assert steps[4].base_t_ns == 160 * MS and steps[3].base_t_ns == 0
    for s in steps:
        assert s.pooled.shape == (ROWS, COLS, 2) and s.pooled.dtype == np.float32
    assert not np.any(steps[0].pooled) and not np.any(steps[4].pooled)
    # frame 3 still measures the squeeze against the free gel: radial, larger at the edges
    assert np.abs(steps[3].pooled).max() > 1.0
    # after the reset only the external shear shows: +u, growing 0.8 px a frame at the centre
    centre = np.array([s.pooled[2:4, 3:5, 0].mean() for s in steps[5:]])
    assert np.all(np.diff(centre) > 0.5) and centre[-1] > 2.0
    assert np.abs(steps[5].pooled[..., 1]).max() < 0.3


def test_shear_estimator_is_deterministic_and_checks_the_image_size() -> None:
    episode = _episode()
    runs = []
    for _ in range(2):
        est = ShearEstimator.from_config(*_sensor())
        runs.append(b"".join(est.step(t, img, g).pooled.tobytes() for t, img, g in episode))
    assert runs[0] == runs[1]
    est.reset()
    with pytest.raises(ValueError, match="320 x 240"):
        est.step(0, np.zeros((H, W + 2, 3), np.uint8), False)
    with pytest.raises(ConfigError):
        ShearEstimator(FlowParams(method="sparse"), ROWS, COLS)


# --- the real GelSight Mini video ------------------------------------------------------


@pytest.mark.parametrize("label, flow, point_bounds", [("default", FlowParams(), (0.35, 0.9)), ("farneback_half w15", HALF, (0.25, 0.7))])
def test_default_flow_agrees_with_tracked_markers_on_the_real_video(label: str, flow: FlowParams,
                                                                   point_bounds: tuple[float, float]) -> None:
    """At quarter resolution a marker is ~1.5 px wide, so the flow at the markers is about half as close as at
    half resolution; the pooled cells (what is drawn) agree as well or better."""
    cap = cv2.VideoCapture(str(real_file(REAL_AVI)))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(to_gray(frame, "bgr"))  # VideoCapture gives BGR
    cap.release()
    assert len(frames) > 200
    rest = detect_markers(frames[0])  # frame 0: no contact
    assert 60 <= len(rest) <= 80
    pos, valid = track_markers(frames, rest)
    assert valid[-1].sum() >= 0.7 * len(rest)
    re, ce = pool_cells(H, ROWS), pool_cells(W, COLS)
    cell = (np.searchsorted(re, rest[:, 1] + 0.5, side="right") - 1) * COLS + np.searchsorted(ce, rest[:, 0] + 0.5, side="right") - 1
    point_err, cell_err, cell_disp = [], [], []
    for t in range(64, len(frames), 4):  # contact frames
        field = shear_field(frames[0], frames[t], flow)
        ok = valid[t]
        disp = pos[t] - rest
        point_err.append(np.linalg.norm(sample_field(field, rest) - disp, axis=1)[ok])
        pooled = mean_pool(field, ROWS, COLS).reshape(-1, 2)
        for c in np.unique(cell[ok]):
            mean_disp = disp[ok & (cell == c)].mean(axis=0)
            cell_err.append(np.linalg.norm(pooled[c] - mean_disp))
            cell_disp.append(np.linalg.norm(mean_disp))
    pe, ce_, cd = np.concatenate(point_err), np.asarray(cell_err), np.asarray(cell_disp)
    rel = ce_.sum() / cd.sum()
    print(
        f"real video, {len(range(64, len(frames), 4))} contact frames: flow at markers vs LK mean {pe.mean():.3f} p95 "
        f"{np.percentile(pe, 95):.3f} px; pooled cells vs mean marker displacement in the cell mean {ce_.mean():.3f} "
        f"p95 {np.percentile(ce_, 95):.3f} px (cells move {cd.mean():.2f} px on average; relative error {rel:.3f})"
    )
    assert cd.max() > 10.0  # the video really moves the gel
    assert pe.mean() < point_bounds[0] and np.percentile(pe, 95) < point_bounds[1]
    assert ce_.mean() < 1.0 and np.percentile(ce_, 95) < 2.5 and rel < 0.2

"""The marker-tracking reference (tactile.markers) against known motion, and ingest's ShearEstimator on the real video.

``detect_markers`` / ``track_markers`` / ``sample_field`` judge the dense flow on the real GelSight Mini video
(``bench/flow_study.py``); here they are first checked on synthetic gels whose motion is known exactly (a uniform
shift, a rotation, rendered by ``synth.gel.render_gel``), then the real video is run through the estimator ingest
uses (``ShearEstimator.from_config`` with the paper rig's sensor, base resets from a grasp signal) and its pooled
field compared with the tracker's marker displacements pooled over the same cells.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
from realdata import real_file

from tapvla_convert.config import load_rig
from tapvla_convert.geometry.sensor import SensorPlane
from tapvla_convert.synth.contact import ContactLoad, displacement_px
from tapvla_convert.synth.gel import GelAppearance, render_gel
from tapvla_convert.tactile import (
    ShearEstimator,
    detect_markers,
    sample_field,
    to_gray,
    track_markers,
)

W, H, M_PER_PX = 320, 240, 5.8e-5
PLANE = SensorPlane(W, H, M_PER_PX, "+x", "-y")
PAPER_RIG = Path(__file__).resolve().parents[1] / "examples" / "paper_rig.yaml"


def hand_lattice(app: GelAppearance, lo: float, hi_u: float, hi_v: float) -> np.ndarray:
    """The appearance's marker lattice by hand: node (i, j) at offset + spacing * Rot(angle) @ (i, j), the nodes
    with lo <= u <= hi_u and lo <= v <= hi_v, row-major."""
    c, s = np.cos(app.lattice_angle_rad), np.sin(app.lattice_angle_rad)
    ii, jj = np.meshgrid(np.arange(-3, 15), np.arange(-3, 12))
    i, j = ii.ravel().astype(float), jj.ravel().astype(float)
    u = app.lattice_offset_px[0] + app.spacing_px * (c * i - s * j)
    v = app.lattice_offset_px[1] + app.spacing_px * (s * i + c * j)
    keep = (u >= lo) & (u <= hi_u) & (v >= lo) & (v <= hi_v)
    pts = np.stack([u[keep], v[keep]], axis=-1)
    return pts[np.lexsort((pts[:, 0], pts[:, 1]))]


def gray(app: GelAppearance, load: ContactLoad | None, rng: np.random.Generator) -> np.ndarray:
    disp = None if load is None else (lambda uv: displacement_px(load, PLANE, uv))
    return to_gray(render_gel(app, W, H, disp, rng), "bgr")


APPEARANCES = {"default": GelAppearance(), "varied_3": GelAppearance.varied(np.random.default_rng(3)),
               "varied_8": GelAppearance.varied(np.random.default_rng(8))}


# ----------------------------------------------------------------------------- synthetic gels, known motion


@pytest.mark.parametrize("name", list(APPEARANCES))
def test_detect_markers_finds_the_lattice_of_the_rest_gel(name: str) -> None:
    """Every marker whose dot (radius + soft edge + detect_markers' 3 px pad) lies inside the image is found, each
    within 0.3 px of its lattice node, and nothing else is. (Default look: nodes u = 27 + 30.5 i, v = 1.5 + 30.5 j;
    the row at v = 1.5 is cut by the border, so 10 columns x 7 rows = 70 markers.)"""
    app = APPEARANCES[name]
    found = detect_markers(gray(app, None, np.random.default_rng(1)))
    # A dot is found when its padded box is inside: centre at least ~R + e/2 + 3 px from the border. Nodes within
    # 4 px of that limit may go either way (the blob's threshold edge), so they are allowed but not required.
    reach = app.dot_radius_px + 0.5 * app.dot_edge_px + 3.0
    required = hand_lattice(app, reach + 2.0, W - 1 - reach - 2.0, H - 1 - reach - 2.0)
    allowed = hand_lattice(app, reach - 2.0, W - 1 - reach + 2.0, H - 1 - reach + 2.0)
    dist = np.linalg.norm(found[:, None] - allowed[None], axis=-1)
    err = dist.min(axis=1)
    print(f"{name}: {len(found)} markers found ({len(required)} required, {len(allowed)} allowed), "
          f"max error {err.max():.3f} px, median {np.median(err):.3f} px")
    assert len(set(dist.argmin(axis=1).tolist())) == len(found), "two detections on one marker"
    assert err.max() <= 0.3
    d_req = np.linalg.norm(required[:, None] - found[None], axis=-1).min(axis=1)
    assert np.all(d_req <= 0.3), f"{int((d_req > 0.3).sum())} interior markers not found"
    if name == "default":
        assert len(found) == 70
        np.testing.assert_allclose(np.unique(np.round(found[:, 0] * 2) / 2), 27.0 + 30.5 * np.arange(10), atol=0.3)
        np.testing.assert_allclose(np.unique(np.round(found[:, 1] * 2) / 2), 1.5 + 30.5 * np.arange(1, 8), atol=0.3)


def _sequence(app: GelAppearance, loads: list[ContactLoad]) -> list[np.ndarray]:
    rng = np.random.default_rng(5)
    return [gray(app, None, rng)] + [gray(app, ld, rng) for ld in loads]


# Measured on these sequences (max / median tracking error over the markers, px):
#   shift (6, -4) px in 6 steps: 0.062 / 0.018;  rotation 0.12 rad in 6 steps (up to 20.5 px): 0.054 / 0.018.
TRACK_TOL_PX = 0.15


def test_track_markers_follows_a_uniform_shift() -> None:
    """The gel slides (du, dv) = (6, -4) px in six steps. The load is a shear with a 10 m patch (uniform to 1e-6 over
    the gel): sensor shear (du, -dv) * m_per_px as the image's v runs along -y. Truth: rest + k/6 * (6, -4)."""
    app = APPEARANCES["default"]
    shift = np.array([6.0, -4.0])
    steps = [shift * k / 6 for k in range(1, 7)]
    loads = [ContactLoad(radius_m=10.0, shear_m=(s[0] * M_PER_PX, -s[1] * M_PER_PX)) for s in steps]
    np.testing.assert_allclose(displacement_px(loads[-1], PLANE, np.array([[10.0, 200.0], [300.0, 20.0]])), [shift, shift], atol=1e-4)
    frames = _sequence(app, loads)
    rest = hand_lattice(app, 12.0, W - 13.0, H - 13.0)
    pos, valid = track_markers(frames, rest)
    assert pos.shape == (7, len(rest), 2) and valid.shape == (7, len(rest))
    assert valid.all(), "a track was lost on a clean shift"
    truth = rest[None] + np.array([np.zeros(2)] + steps)[:, None]
    err = np.linalg.norm(pos - truth, axis=-1)
    print(f"uniform shift: {len(rest)} markers, max error {err.max():.3f} px, median {np.median(err[1:]):.3f} px")
    assert np.array_equal(pos[0], rest)  # the first frame's positions are the given ones
    assert err.max() <= TRACK_TOL_PX


def test_track_markers_follows_a_rotation() -> None:
    """The gel turns 0.12 rad counter-clockwise about its centre (+z, sensor frame) in six steps. In the image
    (u = x, v = -y, centre (159.5, 119.5)) a rest point (u, v) goes to
    u' = cu + cos a (u - cu) + sin a (v - cv),  v' = cv - sin a (u - cu) + cos a (v - cv)."""
    app = APPEARANCES["default"]
    angles = [0.12 * k / 6 for k in range(1, 7)]
    frames = _sequence(app, [ContactLoad(radius_m=10.0, twist_rad=a) for a in angles])
    rest = hand_lattice(app, 12.0, W - 13.0, H - 13.0)
    pos, valid = track_markers(frames, rest)
    cu, cv = (W - 1) / 2.0, (H - 1) / 2.0
    du, dv = rest[:, 0] - cu, rest[:, 1] - cv
    truth = np.stack([np.stack([cu + np.cos(a) * du + np.sin(a) * dv, cv - np.sin(a) * du + np.cos(a) * dv], axis=-1)
                      for a in [0.0] + angles])
    moved = np.linalg.norm(truth[-1] - rest, axis=-1).max()
    err = np.linalg.norm(pos - truth, axis=-1)[valid]
    print(f"rotation: {int(valid[-1].sum())}/{len(rest)} tracks kept, markers move up to {moved:.1f} px, "
          f"max error {err.max():.3f} px, median {np.median(err):.3f} px")
    assert moved > 15.0 and valid[-1].sum() >= len(rest) - 2
    assert err.max() <= TRACK_TOL_PX


def test_track_markers_drops_a_track_that_leaves_the_image() -> None:
    """A marker pushed within the margin (6 px) of the border is invalid from then on, the others stay valid."""
    app = APPEARANCES["default"]
    loads = [ContactLoad(radius_m=10.0, shear_m=(-4.0 * k * M_PER_PX, 0.0)) for k in range(1, 7)]  # 24 px left
    frames = _sequence(app, loads)
    rest = hand_lattice(app, 12.0, W - 13.0, H - 13.0)
    _, valid = track_markers(frames, rest)
    leaves = rest[:, 0] - 24.0 < 6.0  # the first column, u = 27 -> 3
    assert leaves.any() and not valid[-1][leaves].any()
    assert valid[-1][~leaves].all()


def test_sample_field_is_bilinear() -> None:
    """A 3 x 4 field written out; samples by hand (bilinear: the four neighbours weighted by the fractional parts)."""
    fu = np.array([[0.0, 1.0, 2.0, 3.0], [4.0, 5.0, 6.0, 7.0], [8.0, 9.0, 10.0, 11.0]])
    fv = np.array([[1.0, -1.0, 0.0, 2.0], [3.0, 0.0, -2.0, 1.0], [0.0, 4.0, 0.0, -4.0]])
    field = np.stack([fu, fv], axis=-1)
    pts = np.array([[0.0, 0.0], [3.0, 2.0], [1.0, 1.0], [0.5, 0.0], [0.5, 0.5], [1.25, 0.75], [2.5, 1.5], [0.0, 1.5]])
    expected = np.array([
        [0.0, 1.0],  # a node: its value
        [11.0, -4.0],
        [5.0, 0.0],
        [0.5, 0.0],  # halfway between (0, 0) and (1, 0): (0 + 1) / 2, (1 - 1) / 2
        [2.5, 0.75],  # mean of the four nodes: (0 + 1 + 4 + 5) / 4, (1 - 1 + 3 + 0) / 4
        # (1.25, 0.75): weights 0.75*0.25 = 0.1875 on (1, 0), 0.25*0.25 = 0.0625 on (2, 0), 0.75*0.75 = 0.5625 on (1, 1),
        # 0.25*0.75 = 0.1875 on (2, 1); fu there 1, 2, 5, 6 -> 4.25; fv there -1, 0, 0, -2 -> -0.5625
        [0.1875 + 0.125 + 2.8125 + 1.125, 0.1875 * -1.0 + 0.0625 * 0.0 + 0.5625 * 0.0 + 0.1875 * -2.0],
        [0.25 * (6.0 + 7.0 + 10.0 + 11.0), 0.25 * (-2.0 + 1.0 + 0.0 - 4.0)],  # (2.5, 1.5): mean of four
        [0.5 * (4.0 + 8.0), 0.5 * (3.0 + 0.0)],  # (0, 1.5): between (0, 1) and (0, 2)
    ])
    np.testing.assert_allclose(sample_field(field, pts), expected, atol=1e-6)


def test_sample_field_reads_a_smooth_field_at_the_points() -> None:
    """A bilinear field f(u, v) on the 320 x 240 gel is reproduced at any point, to OpenCV remap's 1/32 px step:
    exactly at multiples of 1/32, elsewhere within |grad f| * 1/64 px (the position is rounded to the step)."""
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)

    def f(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.stack([1.0 + 0.02 * u - 0.01 * v + 1e-4 * u * v, -2.0 + 3e-4 * u * v + 0.015 * v], axis=-1)

    field = f(uu, vv)
    rng = np.random.default_rng(0)
    on_step = np.round(rng.uniform(0.0, [W - 1, H - 1], size=(200, 2)) * 32) / 32
    np.testing.assert_allclose(sample_field(field, on_step), f(on_step[:, 0], on_step[:, 1]), atol=2e-5)
    anywhere = rng.uniform(0.0, [W - 1, H - 1], size=(500, 2))
    err = np.abs(sample_field(field, anywhere) - f(anywhere[:, 0], anywhere[:, 1])).max()
    grad = 0.02 + 1e-4 * H + 0.01 + 1e-4 * W + 3e-4 * H + 3e-4 * W + 0.015  # a bound on |df/du| + |df/dv|
    print(f"sample_field off the 1/32 px step: max error {err:.2e} (bound {grad / 64:.2e})")
    assert err <= grad / 64 + 2e-5


# ----------------------------------------------------------------------------- the real video


FPS = 25  # the video's rate (README): frame k at k * 40 ms
PERIOD_NS = 1_000_000_000 // FPS
GRASP_AT, RELEASE_AT = 30, 120  # grasp-state changes: frame 30 (no contact yet), frame 120 (in contact)


@pytest.fixture(scope="module")
def real_video() -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(real_file("gelsight_mini_press_shear_twist.avi")))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    assert len(frames) == 219 and frames[0].shape == (240, 320, 3)
    return frames


@pytest.fixture(scope="module")
def estimated(real_video: list[np.ndarray]):
    """The video through ingest's estimator: the paper rig's left sensor (320 x 240, 6 x 8, its flow) and gripper
    (settle 0.6 s), BGR frames as OpenCV decodes them, grasped from frame 30 to 119."""
    cfg = load_rig(PAPER_RIG)
    sensor = cfg.tactile_sensor("left")
    sensor = dataclasses.replace(sensor, image_width=320, image_height=240)  # (already the Mini's size)
    est = ShearEstimator.from_config(sensor, cfg.gripper, channel_order="bgr")
    settle = round(cfg.gripper.settle_s * FPS)
    steps = [est.step(k * PERIOD_NS, frame, GRASP_AT <= k < RELEASE_AT) for k, frame in enumerate(real_video)]
    return steps, settle, (sensor.grid_rows, sensor.grid_cols)


@pytest.fixture(scope="module")
def tracked(real_video: list[np.ndarray]):
    grays = [to_gray(f, "bgr") for f in real_video]
    rest = detect_markers(grays[0])
    pos, valid = track_markers(grays, rest)
    return rest, pos, valid


def _tracker_pooled(pos: np.ndarray, valid: np.ndarray, t: int, base: int, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Markers' displacement from frame ``base`` to ``t``, averaged per pooling cell (the cell the marker is in at
    the base frame, cells of 40 x 40 px). Returns (rows, cols, 2) and the number of markers per cell."""
    ok = valid[t] & valid[base]
    p, d = pos[base][ok], pos[t][ok] - pos[base][ok]
    r = np.clip((p[:, 1] // (H / rows)).astype(int), 0, rows - 1)
    c = np.clip((p[:, 0] // (W / cols)).astype(int), 0, cols - 1)
    out, n = np.zeros((rows, cols, 2)), np.zeros((rows, cols), dtype=int)
    np.add.at(out, (r, c), d)
    np.add.at(n, (r, c), 1)
    return out / np.maximum(n, 1)[..., None], n


def test_real_video_resets_where_the_grasp_changes_settle(estimated) -> None:
    """The base is the first frame, then re-taken settle_s (0.6 s = 15 frames) after each grasp change: at frame 45
    (no contact) and at frame 135 (in contact); the step says so, the shear there is zero, and base_t_ns is the
    stamp of that frame until the next reset."""
    steps, settle, _ = estimated
    assert settle == 15
    resets = [k for k, s in enumerate(steps) if s.reset]
    assert resets == [0, GRASP_AT + settle, RELEASE_AT + settle]
    base = 0
    for k, s in enumerate(steps):
        base = k if s.reset else base
        assert s.base_t_ns == base * PERIOD_NS, k
        if s.reset:
            assert not s.pooled.any()


def test_real_video_shear_is_still_before_contact_and_grows_with_it(estimated, tracked) -> None:
    """Before the contact (frames 1-54: the tracker sees no marker move more than 0.2 px) the pooled shear stays
    under 0.3 px in every cell (measured 0.18); once the object presses (from ~frame 57) it grows to several px
    (measured 12.4 px in the strongest cell by frame 80)."""
    steps, _, _ = estimated
    rest, pos, valid = tracked
    mag = np.stack([np.linalg.norm(s.pooled, axis=-1).max() for s in steps])
    moved = np.array([np.linalg.norm(pos[t] - rest, axis=-1)[valid[t]].max() for t in range(len(steps))])
    assert moved[:55].max() < 0.2 and moved[60:120].min() > 1.0  # where the contact is, by the tracker
    print(f"pooled shear max before contact {mag[1:55].max():.2f} px, frames 60-134: min {mag[60:135].min():.2f}, "
          f"max {mag[60:135].max():.2f} px")
    assert mag[1:55].max() < 0.3
    assert mag[62:135].min() > 1.0 and mag[60:135].max() > 8.0
    assert mag[70:135].mean() > 5.0


# Measured over frames 60-218 (the contact), cells with a marker and > 1 px of tracked motion (6700 cells):
# relative error |est - trk| / |trk| median 0.099, p90 0.24; cosine median 0.9987, p10 0.988. Without the reset
# at frame 135 (tracker measured from the earlier base) the median relative error after it is ~1.5.
REL_MEDIAN, REL_P90, COS_MEDIAN = 0.2, 0.4, 0.99


def _agreement(steps, pos, valid, rows: int, cols: int, frames: range, base_of) -> tuple[np.ndarray, np.ndarray]:
    rel, cos = [], []
    for t in frames:
        b = base_of(t)
        if t == b:
            continue
        trk, n = _tracker_pooled(pos, valid, t, b, rows, cols)
        est = steps[t].pooled.astype(np.float64)
        ok = (n > 0) & (np.linalg.norm(trk, axis=-1) > 1.0)
        tn, en = np.linalg.norm(trk[ok], axis=-1), np.linalg.norm(est[ok], axis=-1)
        rel.append(np.linalg.norm(est[ok] - trk[ok], axis=-1) / tn)
        cos.append((est[ok] * trk[ok]).sum(axis=-1) / np.maximum(tn * en, 1e-12))
    return np.concatenate(rel), np.concatenate(cos)


def test_real_video_estimator_agrees_with_the_marker_tracker(estimated, tracked) -> None:
    """Pooled estimator field vs the tracked markers' displacement pooled over the same cells, each measured from
    the estimator's base (frame 45 up to frame 134, frame 135 after)."""
    steps, settle, (rows, cols) = estimated
    _, pos, valid = tracked
    first, second = GRASP_AT + settle, RELEASE_AT + settle
    rel, cos = _agreement(steps, pos, valid, rows, cols, range(60, len(steps)), lambda t: first if t < second else second)
    print(f"estimator vs tracker over {rel.size} cells: relative error median {np.median(rel):.3f}, p90 "
          f"{np.percentile(rel, 90):.3f}; cosine median {np.median(cos):.4f}, p10 {np.percentile(cos, 10):.4f}")
    assert rel.size > 3000
    assert np.median(rel) < REL_MEDIAN and np.percentile(rel, 90) < REL_P90 and np.median(cos) > COS_MEDIAN


def test_real_video_field_restarts_from_zero_after_a_reset_in_contact(estimated, tracked) -> None:
    """At frame 135 the gel is already sheared (~10 px). After the reset the field is the motion since frame 135:
    it matches the tracker measured from frame 135, not from the earlier base, and right after the reset it is
    only the frame-to-frame motion (small), where the old base would give the full ~10 px."""
    steps, settle, (rows, cols) = estimated
    _, pos, valid = tracked
    first, second = GRASP_AT + settle, RELEASE_AT + settle
    old, _ = _tracker_pooled(pos, valid, second, first, rows, cols)
    assert np.linalg.norm(old, axis=-1).max() > 8.0  # the gel is loaded when the base is re-taken
    after = range(second + 1, len(steps))
    rel_new, _ = _agreement(steps, pos, valid, rows, cols, after, lambda t: second)
    rel_old, _ = _agreement(steps, pos, valid, rows, cols, after, lambda t: first)
    just_after = np.linalg.norm(steps[second + 1].pooled, axis=-1).max()
    print(f"after the reset at {second}: relative error vs tracker from {second} {np.median(rel_new):.3f}, from "
          f"{first} {np.median(rel_old):.3f}; max pooled shear one frame after the reset {just_after:.2f} px")
    assert np.median(rel_new) < REL_MEDIAN
    assert np.median(rel_old) > 0.6
    assert just_after < 0.5 * np.linalg.norm(old, axis=-1).max()

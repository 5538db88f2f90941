"""Synthetic marker gel: the contact field, the exact inverse warp and the rendered image."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tapvla_convert.errors import ConfigError
from tapvla_convert.geometry.sensor import SensorPlane
from tapvla_convert.synth.contact import (
    MAX_STRAIN,
    ContactLoad,
    Loads,
    dense_displacement_px,
    displacement_m,
    displacement_px,
    strain_bound,
)
from tapvla_convert.synth.gel import (
    GelAppearance,
    illumination_bgr,
    inverse_map_px,
    marker_centres_px,
    marker_darkness,
    render_gel,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))

from realdata import real_file  # noqa: E402

W, H = 320, 240
M_PER_PX = 5.8e-5  # GelSight Mini: 18.6 mm over 320 px
PLANE = SensorPlane(W, H, M_PER_PX)  # u = +x, v = -y
APP = GelAppearance()
REAL_AVI = "gelsight_mini_press_shear_twist.avi"  # in the real-data folder (tests/realdata.py)


def px(value: float) -> float:
    """Pixels -> sensor metres, to write loads in image units."""
    return value * M_PER_PX


def field(load: Loads, plane: SensorPlane = PLANE):  # noqa: ANN201 - a DisplacementPx
    return lambda uv: displacement_px(load, plane, uv)


def grid() -> np.ndarray:
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    return np.stack([uu, vv], axis=-1)


def darkness(img: np.ndarray, app: GelAppearance = APP) -> np.ndarray:
    """Background-normalised marker darkness (0 on plain gel, 1 in a dot's core)."""
    light = illumination_bgr(app, img.shape[1], img.shape[0]).astype(np.float64).sum(axis=2)
    dark = (light - img.astype(np.float64).sum(axis=2)) / (app.dot_darkness * light)
    return np.where(dark > 0.01, dark, 0.0)  # drop uint8 rounding on plain gel


def centroids(dark: np.ndarray, pad: int = 3) -> np.ndarray:
    """Intensity-weighted centroids ``(K, 2)`` of the markers that lie fully inside the image."""
    n, _, stats, _ = cv2.connectedComponentsWithStats((dark > 0.05).astype(np.uint8))
    out = []
    for x, y, w, h, _ in stats[1:n]:
        u0, v0, u1, v1 = x - pad, y - pad, x + w + pad, y + h + pad
        if u0 < 0 or v0 < 0 or u1 > dark.shape[1] or v1 > dark.shape[0]:
            continue  # touches the border: part of the dot is cut off
        win = dark[v0:v1, u0:u1]
        vv, uu = np.mgrid[v0:v1, u0:u1]
        out.append([(win * uu).sum() / win.sum(), (win * vv).sum() / win.sum()])
    return np.asarray(out)


def centroid_errors(measured: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Distance of each measured centroid to its expected position (one-to-one nearest match)."""
    dist = np.linalg.norm(measured[:, None, :] - expected[None, :, :], axis=-1)
    nearest = dist.argmin(axis=1)
    assert len(set(nearest.tolist())) == len(nearest), "two measured markers matched one expected"
    return dist[np.arange(len(measured)), nearest]


def render_first_order(app: GelAppearance, disp) -> np.ndarray:  # noqa: ANN001
    """The shortcut warp p = q - d(q) (what the renderer must NOT do), same shading otherwise."""
    q = grid()
    shade = 1.0 - app.dot_darkness * marker_darkness(app, q - disp(q))
    return np.clip(illumination_bgr(app, W, H) * shade[..., None] + 0.5, 0, 255).astype(np.uint8)


def render_full_grid(app: GelAppearance, disp) -> np.ndarray:  # noqa: ANN001
    """Reference renderer: the exact inverse map solved at every pixel, no culling."""
    p, _, _ = inverse_map_px(disp, grid())
    shade = 1.0 - np.float32(app.dot_darkness) * marker_darkness(app, p).astype(np.float32)
    return np.clip(illumination_bgr(app, W, H) * shade[..., None] + 0.5, 0, 255).astype(np.uint8)


# Loads for the centroid check. Measured on the defaults (max / mean error in px,
# exact inverse vs the first-order shortcut p = q - d(q); run with -s to print them):
#   shear 3 px       0.010 / 0.004   vs 0.060 / 0.017
#   shear 8 px       0.023 / 0.007   vs 0.38  / 0.11
#   twist 0.15 rad   0.017 / 0.008   vs 0.66  / 0.29
#   squeeze 0.05     0.018 / 0.007   vs 0.043 / 0.025
#   combined         0.026 / 0.008   vs 0.76  / 0.18
#   off-centre       0.037 / 0.006   vs 0.69  / 0.11
#   two patches      0.033 / 0.009   vs 0.41  / 0.10
# The exact error left is part pixel sampling, part the true second-order offset of a
# warped disc's centroid from the warped centre (the field curves over the dot).
LOADS = {
    "shear_3px": ContactLoad(shear_m=(px(3.0), 0.0)),
    "shear_8px": ContactLoad(shear_m=(px(5.6), px(-5.7))),
    "twist": ContactLoad(twist_rad=0.15),
    "squeeze": ContactLoad(squeeze=0.05),
    "combined": ContactLoad(centre_m=(0.002, -0.001), radius_m=0.0035, shear_m=(px(5.0), px(-4.0)), twist_rad=-0.1, squeeze=0.03),
    "off_centre": ContactLoad(centre_m=(0.004, 0.003), radius_m=0.003, shear_m=(px(-6.0), px(2.0)), twist_rad=0.1),
    "two_patches": (
        ContactLoad(centre_m=(-0.004, 0.0), radius_m=0.0025, shear_m=(px(4.0), 0.0)),
        ContactLoad(centre_m=(0.004, 0.0), radius_m=0.0025, twist_rad=-0.15, squeeze=0.02),
    ),
}
# Loads whose field bends enough that the shortcut is visibly wrong (> 0.2 px somewhere).
STRONG = {"shear_8px", "twist", "combined", "off_centre", "two_patches"}


@pytest.mark.parametrize("name", list(LOADS))
def test_marker_centroids_follow_ground_truth(name: str) -> None:
    load = LOADS[name]
    disp = field(load)
    rest = marker_centres_px(APP, W, H)
    expected = rest + disp(rest)
    measured = centroids(darkness(render_gel(APP, W, H, disp)))
    assert len(measured) >= 40  # most of the ~70 markers are fully inside
    err = centroid_errors(measured, expected)
    shortcut = centroid_errors(centroids(darkness(render_first_order(APP, disp))), expected)
    print(f"{name}: exact max {err.max():.4f} mean {err.mean():.4f} px; first-order max {shortcut.max():.4f} mean {shortcut.mean():.4f} px")
    assert err.max() < 0.05
    assert err.mean() < 0.015
    if name in STRONG:
        assert shortcut.max() > 0.2 > 4 * err.max()  # the check tells the exact warp from the shortcut


def test_rest_gel_centroids_are_the_lattice() -> None:
    measured = centroids(darkness(render_gel(APP, W, H)))
    err = centroid_errors(measured, marker_centres_px(APP, W, H))
    assert err.max() < 0.01


def test_inverse_map_converges_and_round_trips() -> None:
    disp = field(LOADS["combined"])
    q = grid()
    p, residual, evals = inverse_map_px(disp, q, tol=1e-6)
    assert residual < 1e-6 and evals < 20
    assert np.abs(p + disp(p) - q).max() < 1e-6
    # Forward then inverse gets the rest points back.
    rest = np.random.default_rng(0).uniform([0, 0], [W, H], size=(500, 2))
    back, _, _ = inverse_map_px(disp, rest + disp(rest), tol=1e-8)
    assert np.abs(back - rest).max() < 1e-7
    # The shortcut is off by a good fraction of a pixel where the field bends.
    assert np.abs((q - disp(q)) - p).max() > 0.3


def test_inverse_map_refuses_an_expanding_field() -> None:
    with pytest.raises(ValueError, match="did not converge"):
        inverse_map_px(lambda p: -2.5 * (p - 100.0), grid(), max_iter=30)


@pytest.mark.parametrize(
    "load",
    [LOADS["combined"], LOADS["two_patches"], ContactLoad(shear_m=(px(40.0), px(-25.0)), radius_m=1.0)],
    ids=["combined", "two_patches", "translation_40px"],
)
def test_culled_render_equals_full_grid_solve(load: Loads) -> None:
    # The renderer only solves pixels a marker can reach; it must match solving all of
    # them (also when a large translation brings markers in from outside the image).
    disp = field(load)
    fast = render_gel(APP, W, H, disp).astype(int)
    ref = render_full_grid(APP, disp).astype(int)
    assert np.abs(fast - ref).max() <= 1
    assert np.mean(fast != ref) < 1e-3


def test_zero_load_renders_the_rest_gel() -> None:
    rest = render_gel(APP, W, H)
    assert np.array_equal(render_gel(APP, W, H, field(ContactLoad())), rest)
    assert np.array_equal(render_gel(APP, W, H, field(())), rest)


def test_seeded_renders_are_identical_and_noise_follows_the_seed() -> None:
    disp = field(LOADS["combined"])
    a = render_gel(APP, W, H, disp, np.random.default_rng(7))
    b = render_gel(APP, W, H, disp, np.random.default_rng(7))
    c = render_gel(APP, W, H, disp, np.random.default_rng(8))
    assert a.dtype == np.uint8 and a.shape == (H, W, 3)
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)
    clean = render_gel(APP, W, H, disp).astype(float)
    bright = clean > 20  # away from clipping at 0
    noise = (a.astype(float) - clean)[bright]
    assert abs(noise.std() - np.hypot(APP.noise_sigma, 12**-0.5)) < 0.1  # + uint8 rounding
    assert abs(noise.mean()) < 0.05


def nearest_neighbour_spacing(points: np.ndarray) -> np.ndarray:
    dist = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    np.fill_diagonal(dist, np.inf)
    return dist.min(axis=1)


def test_gel_looks_like_a_marker_gel() -> None:
    img = render_gel(APP, W, H, None, np.random.default_rng(0))
    grey = img.astype(float).mean(axis=2)
    light = illumination_bgr(APP, W, H).mean(axis=2)
    centres = marker_centres_px(APP, W, H)
    iu, iv = np.rint(centres).astype(int).T
    assert np.all(grey[iv, iu] < 0.4 * light[iv, iu])  # dots are dark on the lit gel
    assert np.median(grey) > 60
    # Spacing and size as configured, measured on the image.
    found = centroids(darkness(render_gel(APP, W, H)))
    assert 55 <= len(found) <= 80  # the real Mini shows about 70
    assert np.median(nearest_neighbour_spacing(found)) == pytest.approx(APP.spacing_px, abs=0.02)
    _, _, stats, _ = cv2.connectedComponentsWithStats((darkness(render_gel(APP, W, H)) > 0.5).astype(np.uint8))
    areas = stats[1:, cv2.CC_STAT_AREA]
    assert np.sqrt(np.median(areas) / np.pi) == pytest.approx(APP.dot_radius_px, abs=0.3)
    # Fixed lights: brighter in the middle than in the corners.
    assert light[H // 2, W // 2] > 1.4 * max(light[5, 5], light[5, -5], light[-5, 5], light[-5, -5])


def test_rotated_lattice_spacing() -> None:
    app = GelAppearance(lattice_angle_rad=0.2, lattice_offset_px=(3.0, 4.0))
    centres = marker_centres_px(app, W, H)
    assert np.allclose(nearest_neighbour_spacing(centres), app.spacing_px)
    assert centroid_errors(centroids(darkness(render_gel(app, W, H), app)), centres).max() < 0.01


def test_varied_appearance_is_seeded_and_small() -> None:
    a = GelAppearance.varied(np.random.default_rng(1))
    assert a == GelAppearance.varied(np.random.default_rng(1))
    assert a != GelAppearance.varied(np.random.default_rng(2))
    for seed in range(20):
        v = GelAppearance.varied(np.random.default_rng(seed))
        assert abs(v.spacing_px - APP.spacing_px) < 0.5
        assert np.allclose(v.tint_bgr, APP.tint_bgr, rtol=0.2)
        assert render_gel(v, W, H).shape == (H, W, 3)


def test_overlapping_markers_are_refused() -> None:
    with pytest.raises(ConfigError, match="overlap"):
        GelAppearance(spacing_px=10.0)


def test_defaults_resemble_the_real_gelsight_mini() -> None:
    cap = cv2.VideoCapture(str(real_file(REAL_AVI)))
    ok, frame = cap.read()  # frame 0: no contact
    cap.release()
    assert ok and frame.shape == (H, W, 3)
    synth = render_gel(APP, W, H, None, np.random.default_rng(0))
    for img in (frame, synth):
        grey = img.astype(np.float32).mean(axis=2)
        dark = np.clip(1.0 - grey / cv2.dilate(grey, np.ones((15, 15), np.uint8)), 0.0, 1.0)
        n, _, stats, cents = cv2.connectedComponentsWithStats((dark > 0.5).astype(np.uint8))
        blobs = (stats[1:, cv2.CC_STAT_AREA] > 20) & (stats[1:, cv2.CC_STAT_AREA] < 200)
        assert 60 <= blobs.sum() <= 90
        assert np.median(nearest_neighbour_spacing(cents[1:][blobs])) == pytest.approx(31.0, abs=1.0)
        assert np.sqrt(np.median(stats[1:, cv2.CC_STAT_AREA][blobs]) / np.pi) == pytest.approx(5.0, abs=0.6)


# --- contact field -------------------------------------------------------------------


def test_displacement_px_follows_the_plane_axes() -> None:
    up = ContactLoad(shear_m=(0.0, px(5.0)))  # along sensor +y
    centre = np.array([(W - 1) / 2.0, (H - 1) / 2.0])
    assert np.allclose(displacement_px(up, PLANE, centre), [0.0, -5.0])  # v = -y: up in the image
    flipped = SensorPlane(W, H, M_PER_PX, u_axis="+x", v_axis="+y")
    assert np.allclose(displacement_px(up, flipped, centre), [0.0, 5.0])
    swapped = SensorPlane(W, H, M_PER_PX, u_axis="+y", v_axis="+x")
    assert np.allclose(displacement_px(up, swapped, centre), [5.0, 0.0])
    # The rendered markers near the patch move up by about 5 px too.
    rest = marker_centres_px(APP, W, H)
    moved = centroids(darkness(render_gel(APP, W, H, field(up))))
    near = rest[np.linalg.norm(rest - centre, axis=1) < 40]
    shift = np.array([moved[np.linalg.norm(moved - r, axis=1).argmin()] - r for r in near])
    assert len(near) >= 4
    assert np.all(shift[:, 1] < -4.0) and np.all(np.abs(shift[:, 0]) < 0.05)  # gaussian: w > 0.8 here


def test_twist_is_counter_clockwise_about_plus_z() -> None:
    load = ContactLoad(twist_rad=0.1)
    d = displacement_m(load, np.array([[0.001, 0.0], [0.0, 0.001]]))
    assert d[0, 1] > 0 and abs(d[0, 0]) < 1e-5  # +x point moves towards +y
    assert d[1, 0] < 0 and abs(d[1, 1]) < 1e-5  # +y point moves towards -x
    # In the image (v = -y) a marker right of the patch centre moves up.
    right = np.array([[(W - 1) / 2.0 + 20.0, (H - 1) / 2.0]])
    assert displacement_px(load, PLANE, right)[0, 1] < 0


def test_field_shapes_values_and_superposition() -> None:
    a = ContactLoad(centre_m=(0.001, 0.0), shear_m=(1e-4, -2e-4), twist_rad=0.05)
    b = ContactLoad(centre_m=(-0.002, 0.001), radius_m=0.002, squeeze=0.04)
    pts = np.random.default_rng(0).normal(0.0, 0.004, size=(7, 3, 2))
    assert displacement_m(a, pts).shape == (7, 3, 2)
    assert np.allclose(displacement_m([a, b], pts), displacement_m(a, pts) + displacement_m(b, pts))
    assert a + b == (a, b) and [a] + b == (a, b) and a + [b, a] == (a, b, a)
    assert np.allclose(displacement_m(a, np.array(a.centre_m)), a.shear_m)  # full shear at the centre
    assert np.allclose(displacement_m((), pts), 0.0)
    far = displacement_m(b, np.array([0.05, 0.05]))
    assert np.abs(far).max() < 1e-12  # gaussian weight: nothing far from the patch
    squeeze = displacement_m(b, np.array(b.centre_m) + [[1e-4, 0.0]])
    assert squeeze[0, 0] == pytest.approx(0.04 * 1e-4, rel=2e-3)  # radial, outwards (w ~ 1)
    assert abs(squeeze[0, 1]) < 1e-15
    dense = dense_displacement_px(a, PLANE)
    assert dense.shape == (H, W, 2)
    assert np.allclose(dense[17, 201], displacement_px(a, PLANE, np.array([201.0, 17.0])))


def test_too_much_strain_is_refused() -> None:
    with pytest.raises(ConfigError, match="invertible"):
        displacement_m(ContactLoad(twist_rad=0.6), np.zeros(2))
    with pytest.raises(ConfigError, match="invertible"):
        displacement_m([ContactLoad(squeeze=0.5), ContactLoad(squeeze=0.5)], np.zeros(2))
    with pytest.raises(ConfigError):
        ContactLoad(radius_m=0.0)


def max_jacobian_norm(load: ContactLoad) -> float:
    """Largest spectral norm of the field's Jacobian on a grid around the patch (central differences)."""
    r = load.radius_m
    g = np.linspace(-4 * r, 4 * r, 121)
    xx, yy = np.meshgrid(g + load.centre_m[0], g + load.centre_m[1])
    pts = np.stack([xx, yy], axis=-1)
    h = r * 1e-4
    jx = (displacement_m(load, pts + [h, 0]) - displacement_m(load, pts - [h, 0])) / (2 * h)
    jy = (displacement_m(load, pts + [0, h]) - displacement_m(load, pts - [0, h])) / (2 * h)
    jac = np.stack([jx, jy], axis=-1)  # (..., component, derivative)
    return float(np.linalg.norm(jac, ord=2, axis=(-2, -1)).max())


@settings(max_examples=40, deadline=None)
@given(
    radius=st.floats(0.002, 0.008),
    shear=st.tuples(st.floats(-6e-4, 6e-4), st.floats(-6e-4, 6e-4)),
    twist=st.floats(-0.25, 0.25),
    squeeze=st.floats(-0.1, 0.1),
)
def test_strain_bound_bounds_the_jacobian(radius: float, shear: tuple[float, float], twist: float, squeeze: float) -> None:
    load = ContactLoad(radius_m=radius, shear_m=shear, twist_rad=twist, squeeze=squeeze)
    assert strain_bound(load) < MAX_STRAIN  # the ranges above stay invertible
    assert max_jacobian_norm(load) <= strain_bound(load) + 1e-6

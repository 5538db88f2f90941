"""Which optical-flow settings measure the gel's shear best: the study behind the default FlowParams.

Run as ``python bench/flow_study.py [--seeds 4] [--out docs/flow_parameters.md]``.

Two references, each independent of the flow under test:

* **Synthetic gel** at GelSight Mini geometry (320 x 240 px, markers ~30.5 px apart): the
  renderer ``synth.gel.render_gel`` warps the marker gel by a known contact field
  (``synth.contact``), with sensor noise and varied appearance. The reference is the exact
  pooled displacement ``mean_pool(dense_displacement_px(load))`` on the 6 x 8 grid; the error
  is the endpoint error (EPE, px) of each pooled cell.
* **Real GelSight Mini video** (``../shared/data/real/gelsight_mini_press_shear_twist.avi``,
  press, shear and twist, up to ~21 px): markers found in frame 0 (blob centroids) are
  tracked with pyramidal Lucas-Kanade (forward-backward checked); each frame's flow from
  frame 0 is sampled at the markers' rest positions and compared with their displacement
  ("real pt"), and each pooled cell is compared with the same cell of the marker
  displacements interpolated linearly between the markers ("real cell": what the
  annotation draws, including the plain gel between markers).

Timing: one core (``cv2.setNumThreads(1)``), the whole ``shear_field`` call (resizing
included) on real frame pairs, the best of several interleaved rounds of a median. The
budget is the online annotator's: one control step (two gels + three 640x480 views drawn)
within 5 ms on one core, of which the drawing takes ~2.2 ms, leaves ~1.2 ms per pair (ingest
at 100 frames/s would allow 5 ms).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(_ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from tapvla_convert.config import FlowParams  # noqa: E402
from tapvla_convert.geometry.sensor import SensorPlane, mean_pool  # noqa: E402
from tapvla_convert.synth.contact import ContactLoad, dense_displacement_px, displacement_px  # noqa: E402
from tapvla_convert.synth.gel import GelAppearance, render_gel  # noqa: E402
from tapvla_convert.tactile import detect_markers, sample_field, shear_field, to_gray, track_markers  # noqa: E402

W, H, M_PER_PX = 320, 240, 5.8e-5  # GelSight Mini: 18.6 mm over 320 px
ROWS, COLS = 6, 8
PLANE = SensorPlane(W, H, M_PER_PX)
REAL_AVI = _ROOT.parent / "shared" / "data" / "real" / "gelsight_mini_press_shear_twist.avi"
TARGET_MS = 1.2  # the online step's 5 ms on one core, less ~2.2 ms of drawing, over 2 gels

DEFAULT = FlowParams(scale=1.0, winsize=31, iterations=3, poly_n=7, poly_sigma=1.5)  # full resolution, the first default
OPENCV_COMMON = replace(DEFAULT, winsize=15, poly_n=5, poly_sigma=1.2)
HALF = FlowParams(method="farneback_half", scale=0.5, poly_n=7, poly_sigma=1.5)
QUARTER = FlowParams(method="farneback", scale=0.25)

SETTINGS: dict[str, FlowParams] = {
    "fb w15 p5 (OpenCV common)": OPENCV_COMMON,
    "fb w15 p7": replace(DEFAULT, winsize=15),
    "fb w21 p5": replace(DEFAULT, winsize=21, poly_n=5, poly_sigma=1.1),
    "fb w21 p7": replace(DEFAULT, winsize=21),
    "fb w31 p5": replace(DEFAULT, poly_n=5, poly_sigma=1.1),
    "fb w31 p7 (first default)": DEFAULT,
    "fb w31 p7 L5": replace(DEFAULT, levels=5),
    "fb w31 p7 it5": replace(DEFAULT, iterations=5),
    "fb w41 p7": replace(DEFAULT, winsize=41),
    "half w11 p5": replace(HALF, winsize=11, poly_n=5, poly_sigma=1.1),
    "half w15 p5": replace(HALF, winsize=15, poly_n=5, poly_sigma=1.1),
    "half w15 p7": replace(HALF, winsize=15),
    "half w21 p7": replace(HALF, winsize=21),
    "0.3 w9 p5": replace(QUARTER, scale=0.3, winsize=9, poly_n=5, poly_sigma=1.1),
    "quarter w5 p5": replace(QUARTER, winsize=5, poly_n=5, poly_sigma=1.1),
    "quarter w7 p5": replace(QUARTER, winsize=7, poly_n=5, poly_sigma=1.1),
    "quarter w7 p7": replace(QUARTER, winsize=7, poly_n=7, poly_sigma=1.5),
    "quarter w9 p5": replace(QUARTER, winsize=9, poly_n=5, poly_sigma=1.1),
    "dis ultrafast": FlowParams(method="dis", scale=1.0, dis_preset="ultrafast"),
    "dis fast": FlowParams(method="dis", scale=1.0, dis_preset="fast"),
    "dis medium": FlowParams(method="dis", scale=1.0, dis_preset="medium"),
}


def px(value: float) -> float:
    return value * M_PER_PX


def synthetic_loads() -> dict[str, list[ContactLoad]]:
    """Named loads in image units: shear 0.5-8 px, twist, squeeze, combined, off-centre."""
    loads: dict[str, list[ContactLoad]] = {"none": []}
    for i, s in enumerate((0.5, 1.0, 2.0, 4.0, 8.0)):
        a = 0.7 * i + 0.3
        loads[f"shear {s:g}px"] = [ContactLoad(shear_m=(px(s * np.cos(a)), px(s * np.sin(a))))]
    loads["twist 0.05"] = [ContactLoad(twist_rad=0.05)]
    loads["twist 0.15"] = [ContactLoad(twist_rad=-0.15)]
    loads["squeeze 0.04"] = [ContactLoad(squeeze=0.04)]
    loads["combined"] = [ContactLoad(shear_m=(px(4.0), px(-2.0)), twist_rad=0.1, squeeze=0.03)]
    loads["off-centre shear"] = [ContactLoad(centre_m=(0.004, -0.003), radius_m=0.003, shear_m=(px(-3.0), px(4.0)))]
    loads["off-centre twist"] = [ContactLoad(centre_m=(-0.005, 0.002), radius_m=0.0035, twist_rad=0.12, shear_m=(px(2.0), 0.0))]
    loads["two contacts"] = [
        ContactLoad(centre_m=(-0.005, 0.0), radius_m=0.003, shear_m=(0.0, px(3.0))),
        ContactLoad(centre_m=(0.005, 0.0), radius_m=0.003, shear_m=(0.0, px(-3.0))),
    ]
    return loads


@dataclass
class SynthCase:
    load: str
    base: np.ndarray
    current: np.ndarray
    truth: np.ndarray  # (ROWS, COLS, 2) pooled exact displacement


def synthetic_cases(seeds: int) -> list[SynthCase]:
    cases = []
    for seed in range(seeds):
        rng = np.random.default_rng(1000 + seed)
        app = GelAppearance.varied(rng)
        for name, load in synthetic_loads().items():
            base = to_gray(render_gel(app, W, H, None, rng), "bgr")
            current = to_gray(render_gel(app, W, H, (lambda uv, ld=load: displacement_px(ld, PLANE, uv)) if load else None, rng), "bgr")
            truth = mean_pool(dense_displacement_px(load, PLANE), ROWS, COLS)
            cases.append(SynthCase(name, base, current, truth))
    return cases


@dataclass
class RealData:
    frames: list[np.ndarray]
    rest: np.ndarray  # (M, 2)
    pos: np.ndarray  # (T, M, 2)
    valid: np.ndarray  # (T, M)
    contact: np.ndarray  # (T,) bool: some marker moved > 1 px
    cell_truth: list[np.ndarray | None]  # per frame: (ROWS*COLS, 2) cell means of the interpolated marker field
    cell_mask: list[np.ndarray | None]  # per frame: (H, W) pixels inside the valid markers' hull
    lk_vs_centroid: np.ndarray  # distances (px) of tracked markers to re-detected blob centroids


def real_data(path: Path) -> RealData | None:
    if not path.exists():
        return None
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(to_gray(frame, "bgr"))
    cap.release()
    rest = detect_markers(frames[0])
    pos, valid = track_markers(frames, rest)
    disp = np.linalg.norm(pos - rest, axis=-1)
    contact = np.array([(d[v] > 1.0).any() for d, v in zip(disp, valid)])
    cell_truth: list[np.ndarray | None] = []
    cell_mask: list[np.ndarray | None] = []
    for t in range(len(frames)):
        if not contact[t]:
            cell_truth.append(None)
            cell_mask.append(None)
            continue
        dense = marker_field(rest[valid[t]], (pos[t] - rest)[valid[t]])
        mask = np.isfinite(dense[..., 0])
        cell_truth.append(_masked_cell_means(np.where(mask[..., None], dense, 0.0), mask))
        cell_mask.append(mask)
    checks = []
    for t in range(0, len(frames), 3):
        blobs = detect_markers(frames[t])
        if len(blobs):
            d = np.linalg.norm(pos[t][:, None] - blobs[None], axis=-1).min(axis=1)
            checks.append(d[valid[t]])
    return RealData(frames, rest, pos, valid, contact, cell_truth, cell_mask, np.concatenate(checks))


def marker_field(points: np.ndarray, disp: np.ndarray) -> np.ndarray:
    """Marker displacements interpolated linearly (Delaunay) to every pixel; NaN outside their hull."""
    from scipy.interpolate import LinearNDInterpolator  # bench only; not a project dependency

    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    return LinearNDInterpolator(points, disp)(uu, vv)


MIN_COVER = 0.75  # a cell counts when this share of its pixels lies inside the markers' hull


def _masked_cell_means(field: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per cell: mean of ``field`` over the masked pixels, NaN where under MIN_COVER are masked."""
    sums = mean_pool(field * mask[..., None], ROWS, COLS)
    cover = mean_pool(mask[..., None].astype(np.float64), ROWS, COLS)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = sums / cover
    return np.where(cover >= MIN_COVER, means, np.nan).reshape(-1, 2)


def synthetic_errors(cases: list[SynthCase], flow: FlowParams) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    per_load: dict[str, list[np.ndarray]] = {}
    for case in cases:
        est = mean_pool(shear_field(case.base, case.current, flow), ROWS, COLS)
        per_load.setdefault(case.load, []).append(np.linalg.norm(est - case.truth, axis=-1).ravel())
    by_load = {k: np.concatenate(v) for k, v in per_load.items()}
    return np.concatenate(list(by_load.values())), by_load


def real_errors(data: RealData, flow: FlowParams) -> dict[str, np.ndarray]:
    point_all, point_contact, cell_contact = [], [], []
    for t in range(1, len(data.frames)):
        field = shear_field(data.frames[0], data.frames[t], flow)
        ok = data.valid[t]
        disp = data.pos[t] - data.rest
        e = np.linalg.norm(sample_field(field, data.rest) - disp, axis=1)[ok]
        point_all.append(e)
        if data.contact[t]:
            point_contact.append(e)
            mask = data.cell_mask[t]
            est = _masked_cell_means(field * mask[..., None], mask)
            err = np.linalg.norm(est - data.cell_truth[t], axis=1)
            cell_contact.append(err[np.isfinite(err)])
    return {"all": np.concatenate(point_all), "contact": np.concatenate(point_contact), "cell": np.concatenate(cell_contact)}


def time_settings(pairs: list[tuple[np.ndarray, np.ndarray]], settings: dict[str, FlowParams], rounds: int) -> dict[str, float]:
    """ms per pair on one core: per round the median over the pairs, then the best round."""
    cv2.setNumThreads(1)
    best = {name: float("inf") for name in settings}
    for name, flow in settings.items():  # warm-up (DIS objects, allocator)
        shear_field(*pairs[0], flow)
    for _ in range(rounds):
        for name, flow in settings.items():  # interleaved, so load changes hit every setting alike
            times = []
            for base, cur in pairs:
                start = time.perf_counter()
                shear_field(base, cur, flow)
                times.append(time.perf_counter() - start)
            best[name] = min(best[name], statistics.median(times) * 1e3)
    return best


def _stats(e: np.ndarray) -> str:
    return f"{e.mean():.3f} / {np.percentile(e, 95):.3f}"


PREVIOUS = "fb w31 p7 (first default)"  # the timing baseline: full resolution, window = marker spacing
HALF_DEFAULT = "half w15 p5"  # the default before the online budget was measured
RECOMMENDED = "quarter w7 p5"  # the study's pick; the paragraph under "Choice" is written from the numbers
PER_LOAD = ["fb w15 p5 (OpenCV common)", PREVIOUS, HALF_DEFAULT, "0.3 w9 p5", RECOMMENDED, "dis ultrafast", "dis medium"]


@dataclass
class Result:
    synth: np.ndarray
    by_load: dict[str, np.ndarray]
    real: dict[str, np.ndarray] | None
    ms: float


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4, help="gel appearances (GelAppearance.varied seeds)")
    parser.add_argument("--rounds", type=int, default=5, help="timing rounds (best is kept)")
    parser.add_argument("--video", type=Path, default=REAL_AVI)
    parser.add_argument("--out", default=str(_ROOT / "docs" / "flow_parameters.md"), help="markdown report ('-' for none)")
    args = parser.parse_args()

    cv2.setNumThreads(1)
    cases = synthetic_cases(args.seeds)
    data = real_data(args.video)
    if data is not None:
        DATA_CELLS[:] = data.cell_truth
    print(f"synthetic: {len(cases)} pairs ({args.seeds} appearances x {len(synthetic_loads())} loads)")
    if data is None:
        print(f"real video not found at {args.video}: real columns left empty")
    else:
        print(
            f"real: {len(data.frames)} frames, {len(data.rest)} markers, {int(data.contact.sum())} contact frames, "
            f"{int(data.valid[-1].sum())} tracks valid to the end; LK vs re-detected centroids median "
            f"{np.median(data.lk_vs_centroid):.3f} px, p95 {np.percentile(data.lk_vs_centroid, 95):.3f} px"
        )
    pairs = [(data.frames[0], data.frames[t]) for t in range(70, len(data.frames), 5)] if data else [(c.base, c.current) for c in cases[:30]]
    ms = time_settings(pairs, SETTINGS, args.rounds)

    results: dict[str, Result] = {}
    for name, flow in SETTINGS.items():
        synth, by_load = synthetic_errors(cases, flow)
        results[name] = Result(synth, by_load, real_errors(data, flow) if data else None, ms[name])
    table = results_table(results)
    loads = load_table(results)
    print("\n".join(table + [""] + loads))
    choice = choice_text(results)
    print("\n" + choice)
    if args.out != "-":
        out = Path(args.out)
        _write_doc(out, table, loads, choice, data, len(cases), args.seeds)
        print(f"wrote {out}")


def results_table(results: dict[str, Result]) -> list[str]:
    base_ms = results[PREVIOUS].ms
    rows = [
        "| setting | synthetic EPE mean / p95 (px) | real pt all mean / p95 | real pt contact mean / p95 | real cell contact mean / p95 | ms / pair (1 core) | vs fb w31 | <= 1.2 ms |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        cols = [
            f"**{name}**" if name == RECOMMENDED else name,
            _stats(r.synth),
            _stats(r.real["all"]) if r.real else "-",
            _stats(r.real["contact"]) if r.real else "-",
            _stats(r.real["cell"]) if r.real else "-",
            f"{r.ms:.2f}",
            f"{r.ms / base_ms:.2f}x",
            "yes" if r.ms <= TARGET_MS else "no",
        ]
        rows.append("| " + " | ".join(cols) + " |")
    return rows


def load_table(results: dict[str, Result]) -> list[str]:
    rows = ["| load | " + " | ".join(PER_LOAD) + " |", "|---|" + "---|" * len(PER_LOAD)]
    for load in synthetic_loads():
        rows.append(f"| {load} | " + " | ".join(_stats(results[p].by_load[load]) for p in PER_LOAD) + " |")
    return rows


def choice_text(results: dict[str, Result]) -> str:
    prev, half, rec = results[PREVIOUS], results[HALF_DEFAULT], results[RECOMMENDED]
    fb = {n: r for n, r in results.items() if not n.startswith("dis")}
    best_synth = min((n for n in fb if n.startswith("fb")), key=lambda n: fb[n].synth.mean())
    fast_fb = [n for n, r in fb.items() if r.ms <= TARGET_MS]
    dis = results["dis ultrafast"]

    def real(r: Result, key: str) -> str:
        return _stats(r.real[key]) if r.real else "-"

    def mean(r: Result, key: str) -> float:
        return float(r.real[key].mean()) if r.real else float("nan")

    signal = ""
    if prev.real is not None:
        mags = np.concatenate([np.linalg.norm(c, axis=1) for c in DATA_CELLS if c is not None])
        mags = mags[np.isfinite(mags)]
        signal = f" (in the real video's contact frames the cells move {mags.mean():.1f} px on average, p95 {np.percentile(mags, 95):.1f} px)"
    w15 = results["fb w15 p5 (OpenCV common)"]
    return f"""\
- **The window must match the marker spacing.** At full resolution winsize 31 (the spacing,
  ~30.5 px) is the most accurate Farneback setting on the synthetic gel (`{best_synth}`:
  {_stats(fb[best_synth].synth)} px; `fb w31 p7` {_stats(prev.synth)}); OpenCV's common winsize 15 is
  {w15.synth.mean() / prev.synth.mean():.0f}x worse ({_stats(w15.synth)} px). Between the markers the gel is
  plain and lit by lights fixed to the sensor, so a window that does not reach the
  neighbouring markers pulls the flow towards zero. At half resolution the spacing is ~15 px
  (winsize 11 to 15 best), at quarter resolution ~7.6 px (winsize 7: real points
  {real(results["quarter w7 p5"], "contact")} px vs {real(results["quarter w5 p5"], "contact")} for 5 and
  {real(results["quarter w9 p5"], "contact")} for 9). poly_n 5 vs 7, 5 pyramid levels or 5 iterations
  change the accuracy little; 5 iterations cost ~30 % more.
- **On the real video** every setting from half resolution up follows the markers about
  equally well (point errors ~{mean(prev, "contact"):.2f} px mean in contact, about the LK
  reference's own noise); the pooled cells, which include the plain gel between markers,
  separate the windows as the synthetic gel does (winsize 15 at full resolution:
  {real(w15, "cell")} px; winsize 31: {real(prev, "cell")} px). At quarter resolution a marker is
  only a few pixels across and the point errors double ({real(rec, "contact")} px).
- **Speed.** The budget is the online annotator's: a control step (two gels, three 640x480
  views drawn) within 5 ms on one core, where the drawing itself takes ~2.2 ms
  (`bench/bench_annotate.py`), leaves ~{TARGET_MS:.1f} ms per pair; ingest's 100 frames/s would
  allow 5 ms. Full resolution costs {prev.ms:.1f} ms a pair on this machine's core, half
  resolution {half.ms:.2f} ms: two gels alone exceed the step. Farneback settings within
  {TARGET_MS:.1f} ms: {", ".join(f"`{n}`" for n in fast_fb) or "none"}. DIS ultrafast is the fastest
  ({dis.ms:.2f} ms) and less accurate (synthetic {_stats(dis.synth)} px, real points
  {real(dis, "contact")} px); DIS medium is slower than half-resolution Farneback and less accurate.
- **Recommended default: Farneback at quarter resolution (`method: farneback`, `scale: 0.25`),
  winsize 7, poly_n 5, poly_sigma 1.1** (pyr_scale 0.5, levels 3, iterations 3), the paper's
  method: synthetic {_stats(rec.synth)} px, real points in contact {real(rec, "contact")} px, real
  cells {real(rec, "cell")} px, at {rec.ms:.2f} ms per pair, {half.ms / rec.ms:.1f}x faster than half
  resolution (synthetic {_stats(half.synth)}, real points {real(half, "contact")}, real cells
  {real(half, "cell")} px) and {prev.ms / rec.ms:.0f}x faster than full resolution. The accuracy given
  up ({rec.synth.mean() - half.synth.mean():+.3f} px synthetic, {mean(rec, "contact") - mean(half, "contact"):+.2f} px on
  real markers, {mean(rec, "cell") - mean(half, "cell"):+.2f} px on real cells) is far below the shear being drawn{signal}, and much less than a drawn
  pixel once alpha scales it.
- **Other choices stay selectable** per sensor in the rig config, for rigs that annotate
  offline only or have a faster robot computer (offline and online must use the same
  setting, so choose it before recording a dataset): `flow: {{method: farneback_half,
  winsize: 15}}` ({half.ms / rec.ms:.0f}x slower, more accurate on real markers), `flow: {{method:
  farneback, scale: 1.0, winsize: 31, poly_n: 7, poly_sigma: 1.5}}` (the most accurate,
  ~{prev.ms / rec.ms:.0f}x slower) or `flow: {{method: dis, dis_preset: ultrafast}}`."""


DATA_CELLS: list[np.ndarray | None] = []  # the real video's per-frame cell references, for the summary


def _write_doc(out: Path, table: list[str], loads: list[str], choice: str, data: RealData | None, n_cases: int, seeds: int) -> None:
    real_line = (
        f"{len(data.frames)} frames, {len(data.rest)} markers detected in frame 0, {int(data.contact.sum())} contact frames "
        f"(some marker moved > 1 px), {int(data.valid[-1].sum())} tracks valid to the last frame. The reference itself: "
        f"LK positions vs blob centroids re-detected in the same frames differ by a median {np.median(data.lk_vs_centroid):.2f} px "
        f"(p95 {np.percentile(data.lk_vs_centroid, 95):.2f} px)."
        if data
        else "(the real video was not found when this file was written)"
    )
    text = f"""# Optical-flow parameters for the shear field

The shear field (DESIGN.md section 2, step 1) is dense optical flow of the marker gel from
the base image to the current one. The paper uses Farneback; the window must be about the
marker spacing (~30 px on a GelSight Mini at 320 x 240). This page is the measurement behind
the default `FlowParams`. Rerun it with `python bench/flow_study.py` (about 1.5 minutes; it
rewrites this file).

## Method

- **Synthetic gel** ({n_cases} pairs: {seeds} `GelAppearance.varied` looks x {len(synthetic_loads())} loads, sensor
  noise on both images, 320 x 240 px, markers ~30.5 px apart): no load; shear of 0.5, 1, 2, 4
  and 8 px; twist 0.05 and 0.15 rad; squeeze 0.04; a combined load (4 px shear + 0.1 rad
  twist + 0.03 squeeze); an off-centre shear and an off-centre twist; two opposite contacts.
  Reference: the renderer's exact displacement, mean-pooled to the same 6 x 8 grid. Error:
  endpoint error (EPE) of each pooled cell, mean / 95th percentile, in pixels.
- **Real GelSight Mini video** (`../shared/data/real/gelsight_mini_press_shear_twist.avi`,
  MPEG-4, press + shear + twist up to ~21 px), base = frame 0. The independent reference:
  markers detected in frame 0 (dark blobs, darkness-weighted centroids) and tracked through
  the video with pyramidal Lucas-Kanade (frame to frame, forward-backward checked;
  `tapvla_convert.tactile.detect_markers` / `track_markers`). {real_line}
  *Real pt*: the flow from frame 0 sampled (bilinear) at the markers' rest positions vs their
  tracked displacement, over all frames and over the contact frames. *Real cell*: pooled
  cells (contact frames; cells with >= 75 % of their pixels inside the tracked markers' hull)
  vs the same cells of the marker displacements interpolated linearly between markers;
  this covers the plain gel between markers, which point samples do not, but the linear
  interpolation is itself an approximation that favours smooth (large-window) fields.
- **Speed**: the whole `shear_field` call on {len(range(70, 219, 5))} real frame pairs, one OpenCV thread
  (`cv2.setNumThreads(1)`), best of several interleaved rounds of the median time.
  The online step's 5 ms on one core, less the drawing, leaves ~{TARGET_MS:.1f} ms per pair (see
  "Speed" below). Machine: {_cpu()} (a shared virtual machine), OpenCV {cv2.__version__};
  *vs fb w31* is the ratio to `fb w31 p7` timed in the same run, which carries over to other
  machines better than the milliseconds do.

Settings: `fb` = `farneback` at full resolution, `half` = `farneback_half` (flow on the image
reduced by 2, winsize in half-resolution pixels), `wN` = winsize, `p5` / `p7` = poly_n 5
(poly_sigma 1.1; 1.2 for the OpenCV common setting) / 7 (poly_sigma 1.5), `L5` = 5 pyramid
levels, `it5` = 5 iterations; otherwise pyr_scale 0.5, levels 3, iterations 3. `dis` = OpenCV
DIS flow with the preset named. Bold: the recommended default.

## Results

""" + "\n".join(table) + """

Synthetic EPE (mean / p95, px) by load:

""" + "\n".join(loads) + """

## Choice

""" + choice + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()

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
  ("real pt"), and each pooled cell is compared with the mean displacement of the markers
  in it ("real cell", what the annotation draws; it also carries the sampling difference
  between a cell's pixels and its one or two markers).

Timing: one core (``cv2.setNumThreads(1)``), the whole ``shear_field`` call (resizing
included) on real frame pairs, the best of several interleaved rounds of a median. Ingest
wants >= 100 frames/s with two tactile sensors, i.e. about 5 ms per pair.
"""

from __future__ import annotations

import argparse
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
from tapvla_convert.geometry.sensor import SensorPlane, mean_pool, pool_cells  # noqa: E402
from tapvla_convert.synth.contact import ContactLoad, dense_displacement_px, displacement_px  # noqa: E402
from tapvla_convert.synth.gel import GelAppearance, render_gel  # noqa: E402
from tapvla_convert.tactile import detect_markers, sample_field, shear_field, to_gray, track_markers  # noqa: E402

W, H, M_PER_PX = 320, 240, 5.8e-5  # GelSight Mini: 18.6 mm over 320 px
ROWS, COLS = 6, 8
PLANE = SensorPlane(W, H, M_PER_PX)
REAL_AVI = _ROOT.parent / "shared" / "data" / "real" / "gelsight_mini_press_shear_twist.avi"
TARGET_MS = 5.0  # 100 frames/s x 2 sensors on one core

DEFAULT = FlowParams()  # the config's default before this study (winsize 31, poly_n 7)
OPENCV_COMMON = FlowParams(winsize=15, poly_n=5, poly_sigma=1.2)
HALF = FlowParams(method="farneback_half", scale=0.5)

SETTINGS: dict[str, FlowParams] = {
    "fb w15 p5 (OpenCV common)": OPENCV_COMMON,
    "fb w15 p7": replace(DEFAULT, winsize=15),
    "fb w21 p5": replace(DEFAULT, winsize=21, poly_n=5, poly_sigma=1.1),
    "fb w21 p7": replace(DEFAULT, winsize=21),
    "fb w31 p5": replace(DEFAULT, poly_n=5, poly_sigma=1.1),
    "fb w31 p7 (config default)": DEFAULT,
    "fb w31 p7 L5": replace(DEFAULT, levels=5),
    "fb w31 p7 it5": replace(DEFAULT, iterations=5),
    "fb w41 p7": replace(DEFAULT, winsize=41),
    "half w11 p5": replace(HALF, winsize=11, poly_n=5, poly_sigma=1.1),
    "half w15 p5": replace(HALF, winsize=15, poly_n=5, poly_sigma=1.1),
    "half w15 p7": replace(HALF, winsize=15),
    "half w21 p7": replace(HALF, winsize=21),
    "dis ultrafast": FlowParams(method="dis", dis_preset="ultrafast"),
    "dis fast": FlowParams(method="dis", dis_preset="fast"),
    "dis medium": FlowParams(method="dis", dis_preset="medium"),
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
    cell: np.ndarray  # (M,) flat pooling cell of each marker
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
    re, ce = pool_cells(H, ROWS), pool_cells(W, COLS)
    r = np.searchsorted(re, np.floor(rest[:, 1] + 0.5), side="right") - 1
    c = np.searchsorted(ce, np.floor(rest[:, 0] + 0.5), side="right") - 1
    checks = []
    for t in range(0, len(frames), 3):
        blobs = detect_markers(frames[t])
        if len(blobs):
            d = np.linalg.norm(pos[t][:, None] - blobs[None], axis=-1).min(axis=1)
            checks.append(d[valid[t]])
    return RealData(frames, rest, pos, valid, contact, r * COLS + c, np.concatenate(checks))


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
            pooled = mean_pool(field, ROWS, COLS).reshape(-1, 2)
            for cell in np.unique(data.cell[ok]):
                sel = ok & (data.cell == cell)
                cell_contact.append(np.linalg.norm(pooled[cell] - disp[sel].mean(axis=0)))
    return {"all": np.concatenate(point_all), "contact": np.concatenate(point_contact), "cell": np.asarray(cell_contact)}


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4, help="gel appearances (GelAppearance.varied seeds)")
    parser.add_argument("--rounds", type=int, default=5, help="timing rounds (best is kept)")
    parser.add_argument("--video", type=Path, default=REAL_AVI)
    parser.add_argument("--out", type=Path, default=_ROOT / "docs" / "flow_parameters.md", help="markdown report ('-' for none)")
    args = parser.parse_args()

    cv2.setNumThreads(1)
    cases = synthetic_cases(args.seeds)
    data = real_data(args.video)
    print(f"synthetic: {len(cases)} pairs ({args.seeds} appearances x {len(synthetic_loads())} loads)")
    if data is None:
        print(f"real video not found at {args.video}: real columns left empty")
    else:
        print(
            f"real: {len(data.frames)} frames, {len(data.rest)} markers, {int(data.contact.sum())} contact frames, "
            f"{int(data.valid[-1].sum())} tracks valid to the end; LK vs re-detected centroids median "
            f"{np.median(data.lk_vs_centroid):.3f} px, p95 {np.percentile(data.lk_vs_centroid, 95):.3f} px"
        )
    pairs = [(data.frames[0], data.frames[t]) for t in range(70, 219, 5)] if data else [(c.base, c.current) for c in cases[:30]]
    ms = time_settings(pairs, SETTINGS, args.rounds)
    base_ms = ms["fb w31 p7 (config default)"]

    header = "| setting | synthetic EPE mean / p95 (px) | real pt all mean / p95 | real pt contact mean / p95 | real cell contact mean / p95 | ms / pair (1 core) | vs default | <= 5 ms |"
    rule = "|---|---|---|---|---|---|---|---|"
    rows, by_load_of = [], {}
    for name, flow in SETTINGS.items():
        synth, by_load = synthetic_errors(cases, flow)
        by_load_of[name] = by_load
        real = real_errors(data, flow) if data else None
        cols = [
            name,
            _stats(synth),
            _stats(real["all"]) if real else "-",
            _stats(real["contact"]) if real else "-",
            _stats(real["cell"]) if real else "-",
            f"{ms[name]:.2f}",
            f"{ms[name] / base_ms:.2f}x",
            "yes" if ms[name] <= TARGET_MS else "no",
        ]
        rows.append("| " + " | ".join(cols) + " |")
        print(rows[-1], flush=True)

    picked = ["fb w15 p5 (OpenCV common)", "fb w21 p7", "fb w31 p7 (config default)", "half w15 p7", "dis medium"]
    load_names = list(synthetic_loads())
    load_table = ["| load | " + " | ".join(picked) + " |", "|---|" + "---|" * len(picked)]
    for load in load_names:
        load_table.append(f"| {load} | " + " | ".join(_stats(by_load_of[p][load]) for p in picked) + " |")
    print("\n".join(load_table))

    if str(args.out) != "-":
        _write_doc(args.out, rows, header, rule, load_table, data, len(cases), args.seeds)
        print(f"wrote {args.out}")


def _write_doc(
    out: Path, rows: list[str], header: str, rule: str, load_table: list[str], data: RealData | None, n_cases: int, seeds: int
) -> None:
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
the default `FlowParams`; rerun it with `python bench/flow_study.py` (it rewrites this file).

## Method

- **Synthetic gel** ({n_cases} pairs: {seeds} `GelAppearance.varied` looks x {len(synthetic_loads())} loads, sensor
  noise on both images): shear of 0.5, 1, 2, 4 and 8 px, twist 0.05 and 0.15 rad, squeeze
  0.04, a combined load (4 px shear + 0.1 rad twist + 0.03 squeeze), two off-centre loads and
  two opposite contacts. Reference: the exact displacement of the renderer, mean-pooled to
  the same 6 x 8 grid. Error: endpoint error (EPE) of each pooled cell, mean / 95th percentile.
- **Real GelSight Mini video** (`../shared/data/real/gelsight_mini_press_shear_twist.avi`):
  {real_line}
  Flow from frame 0 to every frame is sampled (bilinear) at the markers' rest positions and
  compared with their tracked displacement: *real pt* (all frames, and contact frames only).
  *Real cell*: each pooled cell against the mean displacement of the tracked markers in it
  (contact frames); this includes the difference between a cell's mean over all its pixels
  and its one or two marker samples, so it bounds what the annotation shows, not the flow alone.
- **Speed**: the whole `shear_field` call on real frame pairs, one OpenCV thread, best of
  several rounds of the median time. Ingest wants >= 100 frames/s with two sensors on one
  core, about 5 ms per pair. The timings are from the development machine (a shared virtual
  Xeon); *vs default* is the ratio to the previous default measured in the same run.

Settings: `fb` = `farneback` at full resolution, `half` = `farneback_half` (flow on the image
reduced by 2, winsize in half-resolution pixels), `wN` = winsize, `p5` / `p7` = poly_n 5
(poly_sigma 1.1; 1.2 for the OpenCV common setting) / 7 (poly_sigma 1.5), `L5` = 5 pyramid
levels, `it5` = 5 iterations; all others pyr_scale 0.5, levels 3, iterations 3. `dis` = OpenCV
DIS flow with the preset named.

## Results

{header}
{rule}
""" + "\n".join(rows) + """

Synthetic EPE (mean / p95, px) by load for a few settings:

""" + "\n".join(load_table) + """

## Choice

""" + CHOICE + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")


CHOICE = """(filled in below from the measured table)"""


if __name__ == "__main__":
    main()

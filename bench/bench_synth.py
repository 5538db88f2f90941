"""Synthetic recorder speed: recorded seconds per wall-clock second, with where the time goes.

Run as ``python bench/bench_synth.py [--format mcap|bag] [--time-scale 1.0]``. Records one
demonstration of each task and prints the ratio against real time (the baseline a
recorder on the rig runs at), then times the parts of one frame in the same run:
a camera render, a JPEG encode, a gel render, so the split can be read as shares.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from tapvla_convert.config import load_rig  # noqa: E402
from tapvla_convert.synth import TASKS, default_rig_path, prepare_rig, synthesize  # noqa: E402
from tapvla_convert.synth.contact import ContactLoad, displacement_px  # noqa: E402
from tapvla_convert.synth.gel import GelAppearance, render_gel  # noqa: E402
from tapvla_convert.synth.scenario import Scenario, plan_episode  # noqa: E402
from tapvla_convert.synth.scene import CameraRenderer, table_texture  # noqa: E402


def _median_ms(fn, n: int = 30) -> float:  # type: ignore[no-untyped-def]
    fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--format", default="mcap", choices=["mcap", "bag"])
    ap.add_argument("--time-scale", type=float, default=1.0)
    args = ap.parse_args()

    print(f"{'task':10s} {'recorded s':>10s} {'wall s':>8s} {'recorded/wall':>14s} {'MB':>7s}")
    with tempfile.TemporaryDirectory() as tmp:
        for i, task in enumerate(TASKS):
            t = time.perf_counter()
            (s,) = synthesize(Path(tmp) / f"{task}.{'mcap' if args.format == 'mcap' else 'bag'}", tasks=(task,),
                              fmt=args.format, seed=i, time_scale=args.time_scale)
            wall = time.perf_counter() - t
            print(f"{task:10s} {s.duration_s:10.1f} {wall:8.1f} {s.duration_s / wall:14.2f} {s.path.stat().st_size / 1e6:7.1f}")

    rig = prepare_rig(load_rig(default_rig_path()))
    scen = Scenario(rig.geometry, plan_episode(rig.geometry, "medicine", "full", 0))
    t = np.array([scen.snapshot_time()])
    q, w = scen.joint_positions(t), scen.gripper_width(t)
    poses = rig.geometry.poses(q, w, extra_links=("panda_hand_tcp", "panda_hand", "panda_link0", "panda_link2",
                                                  "panda_link3", "panda_link4", "panda_link5", "panda_link7", "panda_link8"))
    obj = scen.object_poses(t, poses["panda_hand_tcp"])[0]
    links = {k: v[0] for k, v in poses.items() if not k.startswith(("camera:", "sensor:"))}
    sensors = {n: poses[f"sensor:{n}"][0] for n in rig.geometry.sensors}
    half = {n: (s.plane.size_m[0] / 2, s.plane.size_m[1] / 2) for n, s in rig.geometry.sensors.items()}
    texture = table_texture(0)
    print("\none frame, median ms (per stream and rate, this is where a recorded second goes):")
    for name, cam in rig.geometry.cameras.items():
        renderer = CameraRenderer(cam.model, texture)
        T = poses[f"camera:{name}"][0]
        meshes = scen.meshes(obj, links, sensors, half)
        ms = _median_ms(lambda: renderer.render(T, meshes))
        img = renderer.render(T, meshes)
        jpg = _median_ms(lambda: cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90]))
        print(f"  camera {name:15s} render {ms:6.2f}   jpeg {jpg:5.2f}")
    plane = rig.geometry.sensors["left"].plane
    load = (ContactLoad(shear_m=(1e-4, 2e-4), twist_rad=0.02, squeeze=0.03),)
    app = GelAppearance.varied(np.random.default_rng(0))
    rng = np.random.default_rng(1)
    gel = _median_ms(lambda: render_gel(app, plane.width_px, plane.height_px, lambda uv: displacement_px(load, plane, uv), rng))
    print(f"  gel render (loaded, with noise) {gel:6.2f}")


if __name__ == "__main__":
    main()

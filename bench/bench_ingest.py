"""Ingest speed and memory on one worker, split by phase.

Run as ``python bench/bench_ingest.py [--durations 1 6] [--data DIR]``. Records (or reuses)
synthetic recordings of the paper rig (3 cameras, 2 GelSight) at the given time scales
(1 = about 11 s of recording), ingests each in a fresh process on one core and prints:
frames per second, the share of each phase (read, decode, flow, write), the speed
against real time (dataset frames per second / fps), how often the recording was read
(1: the single pass held) and peak memory, so the memory can be compared across
recording lengths. Two baselines are measured in the same run: the bare read (iterating
every message of the recording without decoding it) and the same ingest with the single
pass turned off (two passes); the last column is the single pass's speed-up over it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

_CHILD = r"""
import json, os, resource, sys, time
from pathlib import Path
os.environ.setdefault("OMP_NUM_THREADS", "1")
import cv2
cv2.setNumThreads(1)
from tapvla_convert.config import load_rig
from tapvla_convert.ingest import IngestOptions, ingest_recording
from tapvla_convert.synth import default_rig_path
from tapvla_convert.workspace import Workspace
rec, ws, single = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3] == "1"
cfg = load_rig(default_rig_path())
t = time.perf_counter()
r = ingest_recording(rec, cfg, Workspace.create(ws, cfg), "bench", IngestOptions(single_pass=single))
wall = time.perf_counter() - t
assert r.status == "done", r.error
print(json.dumps({"wall": wall, "frames": r.frames, "timings": vars(r.timings), "passes": r.passes,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

_BARE = r"""
import sys, time
from mcap.reader import make_reader
t = time.perf_counter(); n = 0
with open(sys.argv[1], "rb") as f:
    for _ in make_reader(f).iter_messages():
        n += 1
print(time.perf_counter() - t)
"""


def _one_core(cmd: list[str]) -> list[str]:
    return ["taskset", "-c", "0", *cmd] if os.path.exists("/usr/bin/taskset") else cmd


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--durations", type=float, nargs="+", default=[1.0, 6.0], help="synth --time-scale values")
    ap.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "tapvla-bench-ingest")
    args = ap.parse_args()
    from tapvla_convert.synth import synthesize

    args.data.mkdir(parents=True, exist_ok=True)
    rows = []
    for scale in args.durations:
        rec = args.data / f"medicine_full_x{scale:g}.mcap"
        if not rec.exists():
            synthesize(rec, tasks=("medicine",), variants=("full",), time_scale=scale, seed=0)
        bare = float(subprocess.run(_one_core([sys.executable, "-c", _BARE, str(rec)]), capture_output=True, text=True,
                                    check=True).stdout)
        runs = {}
        for single in ("0", "1"):
            with tempfile.TemporaryDirectory() as ws:
                out = subprocess.run(_one_core([sys.executable, "-c", _CHILD, str(rec), str(Path(ws) / "w"), single]),
                                     capture_output=True, text=True, check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
            runs[single] = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append((rec, rec.stat().st_size / 1e6, bare, runs["1"], runs["0"]))
    print(f"{'recording':28s} {'MB':>6s} {'frames':>6s} {'wall s':>7s} {'frames/s':>8s} {'x real time':>11s} "
          f"{'read':>5s} {'decode':>6s} {'flow':>5s} {'write':>5s} {'other':>5s} {'passes':>6s} {'peak MB':>8s} "
          f"{'bare read s':>11s} {'2-pass f/s':>10s} {'speed-up':>8s}")
    for rec, mb, bare, r, two in rows:
        t = r["timings"]
        other = r["wall"] - sum(t.values())
        share = {k: 100 * v / r["wall"] for k, v in t.items()}
        fps = r["frames"] / r["wall"]
        fps2 = two["frames"] / two["wall"]
        print(f"{rec.name:28s} {mb:6.0f} {r['frames']:6d} {r['wall']:7.2f} {fps:8.1f} {fps / 10:11.1f} "
              f"{share['read']:4.0f}% {share['decode']:5.0f}% {share['flow']:4.0f}% {share['write']:4.0f}% "
              f"{100 * other / r['wall']:4.0f}% {r['passes']:6d} {r['peak_rss_mb']:8.0f} {bare:11.2f} {fps2:10.1f} "
              f"{fps / fps2:7.2f}x")


if __name__ == "__main__":
    main()

"""Memory against episode length: the peak RSS of every stage for one episode of 0.5 to 10 minutes.

Run as ``python bench/bench_memory.py [--lengths 38 150 300 600] [--data DIR] [--stages ingest ...]``
(``--stages``: only those stages, each with the ones it reads from; ``--stages ingest`` measures ingest alone).
For each length (seconds) it records one single-episode recording of the paper rig (three
cameras, two GelSight, 10 fps; the medicine task done again and again in one episode,
``synthesize(rounds=...)``, each round about 12.8 s; recording is not timed), then runs every
stage as its own ``tapvla`` process, as a user does: ``ingest``, ``stats``, ``annotate``,
``export --format lerobot-v3`` and ``export --format lerobot-v2.1``, and measures each
process's peak RSS (``wait4``'s ``ru_maxrss``: the process and the pool workers it waited
for). It prints, per length, each stage's peak in MB, its ratio to the shortest length's
(goal: flat, about 1.0) and whether it stays under 1 GiB; each stage's level (the median of
its RSS, polled every 0.25 s, over the second half of its run: a peak is one moment, and a
longer run meets higher ones by chance, while the level says whether what a stage holds as it
works grows with the episode) and its ratio; and each stage's wall time and its ratio to the
recording's duration (for information only: nothing is asserted on time).

No pool run: with one episode there is one unit, and the local executor runs a single unit in
the calling process (``run.py``), so a stage's peak here is what a pool worker needs per episode.

The recordings (about 13.4 MB per second of recording) are kept in ``--data`` for the next
run; without it they go to a temporary folder and are deleted. Workspaces and datasets are
deleted after each length. The exit status is 1 when a stage fails or a peak is over 1 GiB.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

LIMIT_MB = 1024.0
STAGES = ("ingest", "stats", "annotate", "export-v3", "export-v2.1")


def stage_args(stage: str, rec: Path, rig: Path, ws: Path, out: Path, workers: int) -> list[str]:
    par = ["--workers", str(workers)] if workers > 1 else []
    return {"ingest": ["ingest", str(rec), "-c", str(rig), "-w", str(ws), *par],
            "stats": ["stats", "-w", str(ws)],
            "annotate": ["annotate", "-w", str(ws), *par],
            "export-v3": ["export", "-w", str(ws), "-o", str(out / "v3"), "--format", "lerobot-v3", *par],
            "export-v2.1": ["export", "-w", str(ws), "-o", str(out / "v21"), "--format", "lerobot-v2.1", *par]}[stage]


def _status_mb(pid: int) -> tuple[float, float] | None:
    """(VmHWM, VmRSS) of /proc/PID/status in MB: the process's peak and its RSS now."""
    try:
        fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
        return int(fields["VmHWM"].split()[0]) / 1024, int(fields["VmRSS"].split()[0]) / 1024
    except (OSError, KeyError, ValueError):
        return None


def _descendants(root: int) -> list[int]:
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                parent[int(d)] = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def run_stage(args: list[str], cwd: Path) -> dict:
    """One ``tapvla`` process: its wall time, its peak RSS with its waited-for children (wait4),
    and the polled peak of the driver and of each descendant (pool workers)."""
    cmd = ["nice", "-n", "19", sys.executable, "-m", "tapvla_convert.cli", *args] if os.nice(0) < 19 else \
        [sys.executable, "-m", "tapvla_convert.cli", *args]
    log = cwd / "stage.log"
    t = time.perf_counter()
    with log.open("w") as f:
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=f, stderr=subprocess.STDOUT,
                                env={**os.environ, "PYTHONPATH": str(ROOT)})
    peaks: dict[int, float] = {}
    level: list[float] = []  # the tree's summed RSS at each poll
    done = threading.Event()

    def poll() -> None:
        while not done.is_set():
            pids = [proc.pid] + _descendants(proc.pid)
            total = 0.0
            for pid in pids:
                got = _status_mb(pid)
                if got is not None:
                    peaks[pid] = max(peaks.get(pid, 0.0), got[0])
                    total += got[1]
            level.append(total)
            done.wait(0.25)

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    seconds = time.perf_counter() - t
    done.set()
    poller.join()
    if proc.returncode != 0:
        sys.exit(f"{' '.join(args[:1])} failed (exit {proc.returncode}):\n{log.read_text()[-3000:]}")
    # Under nice the driver is the `nice` process's exec: the same pid.
    workers = [mb for pid, mb in peaks.items() if pid != proc.pid]
    # The level: the median RSS over the run's second half (the first is start-up and warm-up). A
    # peak is the one highest moment, and a longer run meets higher ones by chance alone; the
    # level tells whether what a stage holds while it works grows with the episode.
    half = level[len(level) // 2:] or [0.0]
    return {"seconds": seconds, "peak_mb": usage.ru_maxrss / 1024, "driver_mb": peaks.get(proc.pid, 0.0),
            "worker_mb": max(workers, default=0.0), "level_mb": statistics.median(half)}


# What needs the package runs in a child: this process stays small, because a child's
# ru_maxrss starts at its parent's RSS (the kernel counts the parent's pages up to exec).
_ROUND_S = """
from tapvla_convert.config import load_rig
from tapvla_convert.synth import default_rig_path, prepare_rig
from tapvla_convert.synth.scenario import plan_episode
rig = prepare_rig(load_rig(default_rig_path()))
print(plan_episode(rig.geometry, "medicine", "full", 0, return_home=True).duration_s)
"""
_RECORD = """
import sys
from pathlib import Path
from tapvla_convert.synth import synthesize
(s,) = synthesize(Path(sys.argv[1]), tasks=("medicine",), variants=("full",), seed=0, rounds=int(sys.argv[2]))
s.truth.unlink()  # not needed here
print(s.duration_s)
"""
_FRAMES = """
import sys
from tapvla_convert.workspace import Workspace
w = Workspace.open(sys.argv[1])
print(sum(w.frames(e, ["frame_index"]).num_rows for e in w.episodes()))
"""


def _python(code: str, *args: object) -> str:
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], check=True, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}).stdout.strip().splitlines()[-1]


def recording(data: Path, length_s: float, round_s: float) -> tuple[Path, float, int]:
    """One single-episode recording of about ``length_s`` seconds (made once, kept in ``data``)."""
    rounds = max(1, round(length_s / round_s))
    rec = data / f"medicine_full_r{rounds}.mcap"
    if not rec.exists():
        tmp = rec.with_name(f".tmp-{rec.name}")
        _python(_RECORD, tmp, rounds)
        tmp.replace(rec)
    return rec, rounds * round_s, rounds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lengths", type=float, nargs="+", default=[38.0, 150.0, 300.0, 600.0],
                    help="episode lengths in seconds (each made of whole rounds of about 12.8 s)")
    ap.add_argument("--data", type=Path, help="keep (and reuse) the recordings here")
    ap.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES),
                    help="the stages to run and measure, in pipeline order (each needs the ones before it: "
                         "'ingest' alone, or 'ingest stats annotate', ...)")
    args = ap.parse_args()
    stages = [s for s in STAGES if s in args.stages]
    need = {"stats": "ingest", "annotate": "stats", "export-v3": "annotate", "export-v2.1": "annotate"}
    missing = sorted({need[s] for s in stages if s in need and need[s] not in stages})
    if missing:
        ap.error(f"--stages needs {', '.join(missing)} too (each stage reads what the one before it wrote)")
    rig = ROOT / "examples" / "paper_rig.yaml"
    round_s = float(_python(_ROUND_S))
    data = args.data or Path(tempfile.mkdtemp(prefix="bench_memory_rec_"))
    data.mkdir(parents=True, exist_ok=True)
    free_gb = shutil.disk_usage(data).free / 1e9
    need_gb = 13.4e-3 * max(args.lengths) * 2.2
    print(f"{free_gb:.0f} GB free in {data}; the longest length needs about {need_gb:.0f} GB at once", flush=True)
    if free_gb < need_gb + 5:
        sys.exit("not enough disk space")
    rows = []
    try:
        for length in sorted(args.lengths):
            t = time.perf_counter()
            rec, duration, rounds = recording(data, length, round_s)
            print(f"recording {rec.name}: {duration:.1f} s, {rounds} round(s), {rec.stat().st_size / 1e9:.2f} GB "
                  f"(made or found in {time.perf_counter() - t:.0f} s)", flush=True)
            tmp = Path(tempfile.mkdtemp(prefix="bench_memory_", dir=data))
            try:
                ws, out = tmp / "ws", tmp / "out"
                out.mkdir()
                res = {}
                for stage in stages:
                    res[stage] = run_stage(stage_args(stage, rec, rig, ws, out, 1), tmp)
                    print(f"  {stage:12s} {res[stage]['peak_mb']:7.0f} MB peak {res[stage]['level_mb']:7.0f} MB level "
                          f"{res[stage]['seconds']:7.1f} s", flush=True)
                    if stage.startswith("export"):
                        shutil.rmtree(out / ("v3" if stage == "export-v3" else "v21"))
                frames = int(_python(_FRAMES, ws))
                rows.append((duration, frames, res))
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            if not args.data:
                rec.unlink()
    finally:
        if not args.data:
            shutil.rmtree(data, ignore_errors=True)

    base = rows[0][2]
    over = False
    print(f"\npeak RSS per stage process (MB; x = ratio to the {rows[0][0]:.0f} s episode; goal: flat, under {LIMIT_MB:.0f} MB)")
    print("| length s | frames | " + " | ".join(stages) + " |")
    print("|---|---|" + "---|" * len(stages))
    for duration, frames, res in rows:
        cells = []
        for s in stages:
            mb = res[s]["peak_mb"]
            over |= mb >= LIMIT_MB
            cells.append(f"{mb:.0f} ({mb / base[s]['peak_mb']:.2f}x)")
        print(f"| {duration:.0f} | {frames} | " + " | ".join(cells) + " |")
    print(f"\nlevel: median RSS over each stage's second half (MB; x = ratio to the {rows[0][0]:.0f} s episode)")
    print("| length s | frames | " + " | ".join(stages) + " |")
    print("|---|---|" + "---|" * len(stages))
    for duration, frames, res in rows:
        print(f"| {duration:.0f} | {frames} | " + " | ".join(
            f"{res[s]['level_mb']:.0f} ({res[s]['level_mb'] / base[s]['level_mb']:.2f}x)" for s in stages) + " |")
    print("\nwall time per stage (s; x = seconds per second of recording; information only)")
    print("| length s | frames | " + " | ".join(stages) + " |")
    print("|---|---|" + "---|" * len(stages))
    for duration, frames, res in rows:
        print(f"| {duration:.0f} | {frames} | " + " | ".join(f"{res[s]['seconds']:.0f} ({res[s]['seconds'] / duration:.2f}x)"
                                                       for s in stages) + " |")
    print(f"\nload average {os.getloadavg()[0]:.2f}; {'a peak is over 1 GiB' if over else 'every peak under 1 GiB'}")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())

"""Same bytes before and after a change that should change no behaviour (a refactor).

Runs the whole pipeline twice on the same inputs: once with the code of a git revision
(``--base``, checked out into a temporary worktree and put first on ``PYTHONPATH``) and
once with the working tree, then compares every file that each run wrote, byte for byte:
the synthetic recordings, the workspace (episodes, shear, stats, annotation, previews)
and the exported datasets (LeRobot v3.0 ``tap`` and v2.1 ``tactile-features``).

    python bench/same_bytes.py --base e2db2c7              # exit 0: identical; 1: a file differs

Both runs use the same relative paths inside their own folder, so nothing that records a
path can differ for that reason alone. Exit 1 lists each file that differs or exists in
one run only.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# The pipeline, as the README's user runs it (relative paths; run inside the run's folder).
STEPS = [
    ["synth", "--out", "recordings", "--task", "medicine", "--task", "gear", "--episodes", "2", "--seed", "3"],
    ["synth", "--out", "recordings/balance_bag_000.bag", "--task", "balance", "--format", "bag", "--seed", "5"],
    ["ingest", "recordings", "-c", "recordings/rig.yaml", "-w", "workspace"],
    ["stats", "-w", "workspace"],
    ["annotate", "-w", "workspace"],
    ["export", "-w", "workspace", "-o", "dataset_v3", "--format", "lerobot-v3", "--variant", "tap"],
    ["export", "-w", "workspace", "-o", "dataset_v21", "--format", "lerobot-v2.1", "--variant", "tactile-features",
     "--resize", "96x128"],
]


def run_pipeline(code: Path, folder: Path) -> None:
    """Every step with the package found in ``code`` (a checkout's root)."""
    folder.mkdir(parents=True)
    env = {**os.environ, "PYTHONPATH": str(code), "PYTHONHASHSEED": "0"}
    for step in STEPS:
        cmd = [sys.executable, "-m", "tapvla_convert.cli", *step]
        done = subprocess.run(cmd, cwd=folder, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            sys.exit(f"{' '.join(step[:1])} failed with the code in {code} (exit {done.returncode}):\n{done.stderr[-3000:]}")


#: Not output: the workspace's lock file holds the pid and stage of the run that held it last.
SKIPPED = {".lock"}


def files_of(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name not in SKIPPED}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True, help="git revision whose output is the reference")
    parser.add_argument("--keep", type=Path, help="keep both runs' files in this folder")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="same_bytes_"))
    base_code = tmp / "base_code"
    try:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base_code), args.base],
                       check=True, capture_output=True)
        run_pipeline(base_code, tmp / "base")
        run_pipeline(ROOT, tmp / "head")
        before, after = files_of(tmp / "base"), files_of(tmp / "head")
        differ = sorted(k for k in before.keys() & after.keys() if before[k] != after[k])
        only = sorted(before.keys() ^ after.keys())
        total = sum(len(v) for v in after.values())
        print(f"{len(after)} files, {total / 1e6:.1f} MB written by the working tree; {len(before)} by {args.base}")
        for k in differ:
            print(f"  differs: {k}")
        for k in only:
            print(f"  only in {'base' if k in before else 'working tree'}: {k}")
        if not differ and not only:
            print("identical: every file is the same bytes")
        if args.keep:
            shutil.copytree(tmp, args.keep, dirs_exist_ok=True, ignore=shutil.ignore_patterns("base_code"))
        return 1 if differ or only else 0
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_code)], capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())

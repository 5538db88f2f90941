"""The built wheel carries schemas/, calibration/ and examples/, and `tapvla synth` runs from it."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)], check=True)
    (whl,) = out.glob("tapvla_convert-*.whl")
    return whl


@pytest.mark.slow
def test_wheel_ships_the_data_folders(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    for needed in ("tapvla_convert/_data/schemas/rig.schema.json",
                   "tapvla_convert/_data/calibration/franka_panda_gelsight.urdf",
                   "tapvla_convert/_data/calibration/paper_rig/extrinsics.yaml",
                   "tapvla_convert/_data/examples/paper_rig.yaml",
                   "tapvla_convert/msgs/franka_msgs/msg/FrankaState.msg"):
        assert needed in names, needed


@pytest.mark.slow
def test_installed_wheel_records_without_the_source_tree(wheel: Path, tmp_path: Path) -> None:
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)], check=True)
    env = {**os.environ, "PYTHONPATH": str(site)}
    where = subprocess.run([sys.executable, "-c", "import tapvla_convert, tapvla_convert.util.resources as r; "
                            "print(tapvla_convert.__file__); print(r.data_dir('calibration'))"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=True).stdout.split()
    assert all(p.startswith(str(site)) for p in where), where
    run = subprocess.run([sys.executable, "-m", "tapvla_convert.cli", "synth", "--task", "medicine", "--variant", "full",
                          "--format", "mcap", "--out", "run.mcap", "--time-scale", "0.3"],
                         cwd=tmp_path, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "run.mcap").stat().st_size > 1_000_000
    assert (tmp_path / "run.mcap.truth.npz").is_file()

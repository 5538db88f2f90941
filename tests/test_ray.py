"""Ray: a real local cluster (two CPUs, shared by these tests) runs the per-episode units of
ingest, annotate and export; the workspace and dataset equal the local run's, byte for byte.

Ray is the optional extra ``tapvla-convert[ray]``; ``scripts/setup.sh`` installs it, so the
test setup runs these. Without it they skip, saying so (and fail with TAPVLA_REQUIRE_RAY=1, as in CI)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))

from conftest import differing, tree_bytes  # noqa: E402

from tapvla_convert.cli import main  # noqa: E402
from tapvla_convert.errors import WorkspaceError  # noqa: E402
from tapvla_convert.run import RayExecutor, run_units  # noqa: E402
from tapvla_convert.synth import default_rig_path  # noqa: E402
from tapvla_convert.workspace import Workspace, safe_name  # noqa: E402


def _invoke(*args: str) -> None:
    res = CliRunner().invoke(main, list(args))
    assert res.exit_code == 0, res.output


def test_a_ray_pipeline_equals_the_local_run(ray_cluster: Any, pipeline_workspace: Path, tmp_path: Path) -> None:
    """Ingest and annotate as Ray tasks from the recordings the session's local workspace was made
    from (one worker, in process), stats between them; then export both: every file equal."""
    local = pipeline_workspace
    recordings = [m["recording"] for m in Workspace.open(local).manifests("ingest")]
    ws = tmp_path / "ws"
    _invoke("ingest", *recordings, "-c", str(default_rig_path()), "-w", str(ws), "--executor", "ray")
    _invoke("stats", "-w", str(ws))
    _invoke("annotate", "-w", str(ws), "--no-preview", "--executor", "ray", "--workers", "2")
    assert differing(tree_bytes(local), tree_bytes(ws)) == []
    _invoke("export", "-w", str(local), "-o", str(tmp_path / "local"))
    _invoke("export", "-w", str(ws), "-o", str(tmp_path / "ray"), "--executor", "ray")
    want = tree_bytes(tmp_path / "local")
    assert sum(k.endswith(".mp4") for k in want) == 3  # three cameras, every episode in one file each
    assert differing(want, tree_bytes(tmp_path / "ray")) == []


@pytest.mark.slow
def test_export_joins_a_running_cluster_by_address(ray_cluster: Any, pipeline_workspace: Path, tmp_path: Path) -> None:
    """A second process (as a user's shell on the head node) joins the cluster with --address."""
    address = ray_cluster.get_runtime_context().gcs_address
    out = tmp_path / "joined"
    cmd = [sys.executable, "-m", "tapvla_convert.cli", "export", "-w", str(pipeline_workspace), "-o", str(out),
           "--format", "lerobot-v2.1", "--codec", "h264", "--executor", "ray", "--address", address]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env={**os.environ, "RAY_ADDRESS": ""})
    assert res.returncode == 0, res.stderr[-3000:]
    _invoke("export", "-w", str(pipeline_workspace), "-o", str(tmp_path / "local"), "--format", "lerobot-v2.1", "--codec", "h264")
    assert differing(tree_bytes(tmp_path / "local"), tree_bytes(out)) == []


def test_a_unit_error_in_a_ray_task_is_raised_as_itself(ray_cluster: Any, tmp_path: Path) -> None:
    # The units must be importable on the workers (the package's, not this test module's).
    assert sorted(run_units(safe_name, [("a/b",), ("c d",)], RayExecutor(workers=1))) == [(0, "a_b"), (1, "c_d")]
    with pytest.raises(WorkspaceError, match="is not a tapvla workspace"):
        list(run_units(Workspace.open, [(tmp_path / "not-a-workspace",), (tmp_path / "nor-this",)], RayExecutor()))


def test_a_wrong_address_is_a_clean_config_error(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed: pip install 'tapvla-convert[ray]'")
    # Refused before the workspace is even opened (none exists here): no work, no output.
    cmd = [sys.executable, "-m", "tapvla_convert.cli", "export", "-w", str(tmp_path / "ws"), "-o", str(tmp_path / "d"),
           "--executor", "ray", "--address", "127.0.0.1:1"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2, res.stderr[-3000:]
    assert "cannot join the Ray cluster at --address 127.0.0.1:1" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "d").exists()

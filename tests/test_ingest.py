"""Ingest against the synthetic rig's ground truth: grid, joints, shear, base resets, images, resume."""

from __future__ import annotations

import math
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from click.testing import CliRunner

from tapvla_convert.cli import main
from tapvla_convert.config import load_rig
from tapvla_convert.sources import open_recording
from tapvla_convert.sources.decode import compressed_bytes, decode_image
from tapvla_convert.synth import default_rig_path, prepare_rig, synthesize
from tapvla_convert.synth.contact import displacement_px
from tapvla_convert.synth.gel import inverse_map_px
from tapvla_convert.synth.scenario import Scenario, plan_episode
from tapvla_convert.synth.truth import GroundTruth, rows_to_loads
from tapvla_convert.workspace import Workspace

sys.path.insert(0, str(Path(__file__).resolve().parent))

from realdata import real_file  # noqa: E402

TIME_SCALE = 0.5


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("rec")
    mcaps = [s.path for s in synthesize(root / "mcap", episodes=4, time_scale=TIME_SCALE, seed=0)]
    bags = [s.path for s in synthesize(root / "medicine_full_ros1.bag", tasks=("medicine",), variants=("full",),
                                       fmt="bag", time_scale=TIME_SCALE, seed=10)]
    return mcaps + bags


@pytest.fixture(scope="module")
def workspace(recordings: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    ws = tmp_path_factory.mktemp("ws") / "work"
    res = CliRunner().invoke(main, ["ingest", *map(str, recordings), "-c", str(default_rig_path()), "-w", str(ws)])
    assert res.exit_code == 0, res.output
    return ws


def _frames(ws: Path, rec: Path) -> dict:
    return pq.read_table(ws / "episodes" / rec.stem / "frames.parquet").to_pydict()


def _scenario(gt: GroundTruth) -> Scenario:
    rig = prepare_rig(load_rig(default_rig_path()))
    plan = plan_episode(rig.geometry, gt.meta["task"], gt.meta["variant"], gt.meta["seed"], TIME_SCALE)
    return Scenario(rig.geometry, plan)


def test_every_recording_becomes_one_episode(workspace: Path, recordings: list[Path]) -> None:
    ws = Workspace.open(workspace)
    assert ws.episodes() == sorted(r.stem for r in recordings)
    for rec in recordings:
        f = _frames(workspace, rec)
        assert f["task"][0] == rec.stem.split("_")[0]
        assert len(f["frame_index"]) > 40


def test_frame_times_are_exactly_one_over_fps_apart(workspace: Path, recordings: list[Path]) -> None:
    for rec in recordings:
        f = _frames(workspace, rec)
        assert np.all(np.diff(f["timestamp_ns"]) == 100_000_000), rec.name
        assert f["frame_index"] == list(range(len(f["frame_index"])))
        assert np.allclose(f["time_s"], np.arange(len(f["time_s"])) / 10.0)


def test_joint_states_equal_the_truth_within_interpolation_error(workspace: Path, recordings: list[Path]) -> None:
    for rec in recordings:
        gt = GroundTruth.for_recording(rec)
        scen = _scenario(gt)
        f = _frames(workspace, rec)
        t = (np.asarray(f["timestamp_ns"]) - gt.meta["t0_ns"]) / 1e9
        q_true = scen.joint_positions(t)
        q = np.asarray(f["joint_positions"])
        # Linear interpolation of 100 Hz samples of a min-jerk teleop trajectory.
        assert np.abs(q - q_true).max() < 2e-4, rec.name
        width = np.asarray(f["gripper_width"])
        assert np.abs(width - scen.gripper_width(t)).max() < 2e-3  # 30 Hz samples of a 0.15 m/s ramp


def test_actions_are_delta_joints_and_the_binary_command(workspace: Path, recordings: list[Path]) -> None:
    f = _frames(workspace, recordings[0])
    q = np.asarray(f["joint_positions"])
    a = np.asarray(f["action"])
    assert a.shape[1] == 8
    assert np.allclose(a[:-1, :7], q[1:] - q[:-1])
    assert set(np.unique(a[:, 7])) <= {0.0, 1.0}
    assert np.array_equal(a[:, 7], (np.asarray(f["gripper_command"]) > 0.5).astype(float))


def _expected_pooled(gt: GroundTruth, sensor: str, stamp: int, base_stamp: int) -> np.ndarray:
    """Flow from the base image to the current one, pooled over base-image pixels, from the true fields."""
    plane = gt.plane(sensor)
    meta = gt.meta["sensors"][sensor]
    t_ns = gt[f"tactile/{sensor}/t_ns"]
    rows = gt[f"tactile/{sensor}/loads"]
    cur = rows_to_loads(rows[int(np.flatnonzero(t_ns == stamp)[0])])
    base = rows_to_loads(rows[int(np.flatnonzero(t_ns == base_stamp)[0])])
    uu, vv = np.meshgrid(np.arange(plane.width_px, dtype=float), np.arange(plane.height_px, dtype=float))
    q = np.stack([uu, vv], axis=-1)

    def d_base(p: np.ndarray) -> np.ndarray:
        return displacement_px(base, plane, p) if base else np.zeros_like(p)

    p, _, _ = inverse_map_px(d_base, q)  # the rest point seen at q in the base image
    d_cur = displacement_px(cur, plane, p) if cur else np.zeros_like(p)
    field = d_cur - d_base(p)
    h, w = plane.height_px // meta["rows"], plane.width_px // meta["cols"]
    return field.reshape(meta["rows"], h, meta["cols"], w, 2).mean(axis=(1, 3))


def test_pooled_shear_matches_the_truth(workspace: Path, recordings: list[Path]) -> None:
    errors = []
    for rec in recordings:
        gt = GroundTruth.for_recording(rec)
        f = _frames(workspace, rec)
        for sensor in ("left", "right"):
            stamps = np.asarray(f[f"stamp_ns.{sensor}"])
            base = np.asarray(f[f"base_frame.{sensor}"])
            shear = np.asarray(f[f"shear.{sensor}"]).reshape(len(stamps), 6, 8, 2)
            for k in range(0, len(stamps), 3):
                want = _expected_pooled(gt, sensor, int(stamps[k]), int(stamps[base[k]]))
                errors.append(np.linalg.norm(shear[k] - want, axis=-1).ravel())
    epe = np.concatenate(errors)
    print(f"pooled shear endpoint error vs truth: mean {epe.mean():.4f} px, p95 {np.percentile(epe, 95):.4f} px, "
          f"max {epe.max():.4f} px over {epe.size} cells")
    assert epe.mean() <= 0.1
    assert np.percentile(epe, 95) <= 0.25


def test_base_resets_exactly_at_the_grasp_transitions(workspace: Path, recordings: list[Path]) -> None:
    settle = load_rig(default_rig_path()).gripper.settle_s
    for rec in recordings:
        gt = GroundTruth.for_recording(rec)
        f = _frames(workspace, rec)
        grasped = np.asarray(f["grasped"])
        t = np.asarray(f["timestamp_ns"])
        changes = np.flatnonzero(grasped[1:] != grasped[:-1]) + 1
        # The grasp state follows the recorded command: it flips at the first frame after the
        # first command message (10 Hz, log time) sent after the true change.
        log = gt["command/log_ns"]
        value = gt["command/value"]
        assert len(changes) == 2, rec.name
        for k, true_change in zip(changes, gt["command/change_ns"]):
            first_msg = log[np.flatnonzero((log >= true_change) & (np.diff(value, prepend=value[0]) != 0))[0]]
            assert t[k - 1] < first_msg <= t[k]
        # A reset falls settle_s after each change, unless the episode ends first.
        expected = [e for e in [0] + [int(k + math.ceil(settle * 10 - 1e-9)) for k in changes] if e < len(grasped)]
        for sensor in ("left", "right"):
            assert np.flatnonzero(f[f"base_reset.{sensor}"]).tolist() == expected, rec.name
            # Every frame's shear is measured from the latest reset at or before it.
            base = np.asarray(f[f"base_frame.{sensor}"])
            assert all(base[k] == max(e for e in expected if e <= k) for k in range(len(base)))


def test_images_are_kept_without_loss(workspace: Path, recordings: list[Path]) -> None:
    rec = recordings[0]
    f = _frames(workspace, rec)
    cam = pq.read_table(workspace / "episodes" / rec.stem / "cameras" / "left_shoulder.parquet").to_pydict()
    wrist = pq.read_table(workspace / "episodes" / rec.stem / "cameras" / "wrist.parquet").to_pydict()
    gel = pq.read_table(workspace / "episodes" / rec.stem / "tactile" / "left.parquet").to_pydict()
    assert cam["frame_index"] == f["frame_index"] and cam["stamp_ns"] == f["stamp_ns.left_shoulder"]
    assert set(cam["format"]) == {"jpeg"} and set(wrist["format"]) == {"rgb8"} and set(gel["format"]) == {"rgb8"}
    want = {("/camera_left/color/image_raw/compressed", s) for s in cam["stamp_ns"][::7]}
    want |= {("/camera_wrist/color/image_raw", s) for s in wrist["stamp_ns"][::7]}
    found = 0
    with open_recording(rec) as r:
        for m in r.messages(["/camera_left/color/image_raw/compressed", "/camera_wrist/color/image_raw"]):
            if (m.topic, m.stamp_ns) not in want:
                continue
            found += 1
            if m.topic.endswith("compressed"):
                i = cam["stamp_ns"].index(m.stamp_ns)
                assert cam["data"][i] == compressed_bytes(m.msg)  # the recording's own JPEG bytes
            else:
                i = wrist["stamp_ns"].index(m.stamp_ns)
                img = np.frombuffer(wrist["data"][i], np.uint8).reshape(wrist["height"][i], wrist["width"][i], 3)
                assert np.array_equal(img, decode_image(m.msg))
    assert found == len(want)


def test_rerun_skips_and_force_redoes(workspace: Path, recordings: list[Path], tmp_path: Path) -> None:
    before = {p: p.stat().st_mtime_ns for p in (workspace / "episodes").rglob("*.parquet")}
    res = CliRunner().invoke(main, ["ingest", str(recordings[-1]), "-c", str(default_rig_path()), "-w", str(workspace)])
    assert res.exit_code == 0 and "skipped" in res.output
    assert before == {p: p.stat().st_mtime_ns for p in (workspace / "episodes").rglob("*.parquet")}
    # --force on a copy (the module's workspace stays as the other tests expect it): the recording is
    # ingested again, every file it owns written anew, with the same bytes.
    ws = tmp_path / "ws"
    shutil.copytree(workspace, ws)
    rec = recordings[-1]
    owned = [ws / "ingest" / f"{rec.stem}.json", *(ws / "episodes" / rec.stem).rglob("*")]
    owned = [p for p in owned if p.is_file()]
    assert len(owned) > 2
    old = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in owned}
    want = _digests(ws)
    res = CliRunner().invoke(main, ["ingest", str(rec), "-c", str(default_rig_path()), "-w", str(ws), "--force"])
    assert res.exit_code == 0, res.output
    (row,) = [line.split() for line in res.output.splitlines() if line.startswith(rec.stem + " ")]
    assert row[1] == "done", res.output  # not "skipped"
    assert [p for p in owned if (p.stat().st_ino, p.stat().st_mtime_ns) == old[p]] == []  # all rewritten
    assert _digests(ws) == want


def _digests(ws: Path) -> dict[str, bytes]:
    return {str(p.relative_to(ws)): p.read_bytes() for p in sorted(ws.rglob("*")) if p.is_file() and p.name != ".lock"}


def test_config_naming_missing_topics_fails_before_any_work(recordings: list[Path], tmp_path: Path) -> None:
    data = yaml.safe_load(default_rig_path().read_text())
    data["cameras"][1]["topic"] = "/camera_right/image_missing"
    data["robot"]["urdf"] = str(load_rig(default_rig_path()).robot.urdf)
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(yaml.safe_dump(data))
    # The config's pkg: paths still resolve from tmp_path; the calibration paths are pkg: too.
    ws = tmp_path / "ws"
    res = CliRunner().invoke(main, ["ingest", str(recordings[0]), "-c", str(cfg), "-w", str(ws)])
    assert res.exit_code == 3
    assert "/camera_right/image_missing" in res.output and "is missing" in res.output
    assert "/camera_right/color/image_raw/compressed" in res.output  # lists what the recording has
    assert "Traceback" not in res.output
    assert not (ws / "episodes").exists()


def test_a_second_run_on_a_locked_workspace_is_refused(workspace: Path, recordings: list[Path]) -> None:
    with Workspace.open(workspace).lock("test"):
        res = CliRunner().invoke(main, ["ingest", str(recordings[0]), "-c", str(default_rig_path()), "-w", str(workspace)])
    assert res.exit_code == 4
    assert "in use" in res.output


def test_workspace_made_with_another_config_is_refused(workspace: Path, recordings: list[Path], tmp_path: Path) -> None:
    data = yaml.safe_load(default_rig_path().read_text())
    data["fps"] = 15
    cfg = tmp_path / "rig15.yaml"
    cfg.write_text(yaml.safe_dump(data))
    res = CliRunner().invoke(main, ["ingest", str(recordings[0]), "-c", str(cfg), "-w", str(workspace)])
    assert res.exit_code == 4
    assert "another rig config" in res.output and "--force" in res.output


def test_inputs_that_are_not_recordings(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_bytes(b"this is not an mcap file")
    res = CliRunner().invoke(main, ["ingest", str(bad), "-c", str(default_rig_path()), "-w", str(tmp_path / "ws")])
    assert res.exit_code == 3
    assert "notes.mcap" in res.output and "Traceback" not in res.output
    assert os.path.exists(bad)


@pytest.mark.slow
def test_two_workers_give_the_same_workspace(recordings: list[Path], workspace: Path, tmp_path: Path) -> None:
    ws = tmp_path / "ws2"
    res = CliRunner().invoke(main, ["ingest", *map(str, recordings), "-c", str(default_rig_path()), "-w", str(ws), "--workers", "2"])
    assert res.exit_code == 0, res.output
    want, got = _digests(workspace), _digests(ws)
    assert got.keys() == want.keys()
    assert [k for k in want if want[k] != got[k]] == []


def test_a_real_bag_without_the_rigs_topics_fails_before_any_work(tmp_path: Path) -> None:
    bag = real_file("ros1_turtlesim_example.bag")
    before = bag.stat().st_mtime_ns, bag.stat().st_size
    ws = tmp_path / "ws"
    res = CliRunner().invoke(main, ["ingest", str(bag), "-c", str(default_rig_path()), "-w", str(ws)])
    assert res.exit_code == 3
    assert "topic /joint_states (joint_state) is missing" in res.output
    assert "/turtle1/pose" in res.output and "turtlesim/msg/Pose" in res.output  # what it has, with types
    assert "Traceback" not in res.output
    assert not ws.exists()
    assert (bag.stat().st_mtime_ns, bag.stat().st_size) == before  # inputs are never modified

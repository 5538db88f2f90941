"""Stale streams and episode markers, on a small hand-built recording of the paper rig's topics.

The right shoulder camera drops out from 1.0 s to 1.6 s; the rules of sync.stale_policy
(drop, split, fail) and a marker topic (split) are checked end to end through ingest.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from tapvla_convert.cli import main
from tapvla_convert.geometry.calibration_io import read_camera_info_yaml
from tapvla_convert.util.resources import data_dir
from tapvla_convert.synth import default_rig_path
from tapvla_convert.synth.gel import GelAppearance, render_gel
from tapvla_convert.synth.messages import Messages
from tapvla_convert.synth.writers import open_recording
from tapvla_convert.workspace import Workspace

T0 = 1_765_000_000_000_000_000
S = 1_000_000_000
DURATION_S = 3.0
GAP = (1.0, 1.6)  # right shoulder camera silent
MARKER_S = 1.85  # leaves the second episode 10 frames: sync.min_episode_frames


def _write(path: Path, markers: bool) -> None:
    msgs = Messages("mcap")
    wrist = read_camera_info_yaml(data_dir("calibration") / "paper_rig" / "wrist_d405.yaml")
    ok, jpg = cv2.imencode(".jpg", np.full((48, 64, 3), 120, np.uint8))
    gel = render_gel(GelAppearance(), 320, 240, None, None)
    events = []
    joints = [f"panda_joint{i}" for i in range(1, 8)]
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])

    def every(rate: float, start: float = 0.0):  # type: ignore[no-untyped-def]
        return np.arange(start, DURATION_S, 1.0 / rate)

    for t in every(100):
        st = T0 + int(round(t * S))
        events.append((st + 1_000_000, "/joint_states", "sensor_msgs/msg/JointState",
                       msgs.joint_state(st, joints, q0 + 0.01 * t)))
    for t in every(30):
        st = T0 + int(round(t * S))
        events.append((st + 2_000_000, "/franka_gripper/joint_states", "sensor_msgs/msg/JointState",
                       msgs.joint_state(st, ["panda_finger_joint1", "panda_finger_joint2"], [0.04, 0.04])))
    for t in every(10):
        events.append((T0 + int(round(t * S)) + 3_000_000, "/teleop/gripper_command", "std_msgs/msg/Float64", msgs.float64(0.0)))
    for topic, rate, gap in (("/camera_left/color/image_raw/compressed", 30, None),
                             ("/camera_right/color/image_raw/compressed", 15, GAP)):
        for t in every(rate):
            if gap and gap[0] < t < gap[1]:
                continue
            st = T0 + int(round(t * S))
            events.append((st + 30_000_000, topic, "sensor_msgs/msg/CompressedImage", msgs.compressed_image(st, "cam", jpg.tobytes())))
    for t in every(15):
        st = T0 + int(round(t * S))
        events.append((st + 20_000_000, "/camera_wrist/color/image_raw", "sensor_msgs/msg/Image",
                       msgs.image(st, "wrist", np.zeros((8, 8, 3), np.uint8), "rgb8")))
        events.append((st + 20_000_001, "/camera_wrist/color/camera_info", "sensor_msgs/msg/CameraInfo",
                       msgs.camera_info(st, "wrist", wrist.width, wrist.height, wrist.K, wrist.D)))
    for name in ("left", "right"):
        for t in every(25):
            st = T0 + int(round(t * S))
            events.append((st + 25_000_000, f"/gelsight_{name}/image_raw", "sensor_msgs/msg/Image", msgs.image(st, name, gel, "bgr8")))
    if markers:
        events.append((T0 + int(MARKER_S * S), "/episode_marker", "std_msgs/msg/String", msgs.string("next")))
    events.sort(key=lambda e: e[0])
    with open_recording(path, "mcap") as w:
        for log, topic, msgtype, msg in events:
            w.write(topic, msgtype, msg, log)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("stale") / "medicine_dropout.mcap"
    _write(path, markers=True)
    return path


def _config(tmp: Path, policy: str, split: bool = False) -> Path:
    data = yaml.safe_load(default_rig_path().read_text())
    data["sync"]["stale_policy"] = policy
    if split:
        data["split"] = {"topic": "/episode_marker", "type": "std_msgs/msg/String"}
    path = tmp / f"rig_{policy}_{split}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _ingest(recording: Path, cfg: Path, ws: Path):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(main, ["ingest", str(recording), "-c", str(cfg), "-w", str(ws)])


def _episode_times(ws: Path) -> dict[str, np.ndarray]:
    w = Workspace.open(ws)
    return {e: (np.asarray(w.frames(e, ["timestamp_ns"]).column(0).to_pylist()) - T0) / S for e in w.episodes()}


def test_drop_removes_the_stale_frames_and_counts_them(recording: Path, tmp_path: Path) -> None:
    res = _ingest(recording, _config(tmp_path, "drop"), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    (times,) = _episode_times(tmp_path / "ws").values()
    # Right camera (15 Hz, tolerance 0.08 s) is silent from 1.0 to 1.6 s: frames 1.1 .. 1.5 go. (The grid
    # starts 3 ms after T0: the command stream is stamped with its log time.)
    assert not np.any((times > 1.05) & (times < 1.55))
    assert np.any(np.isclose(times, 1.0, atol=0.01)) and np.any(np.isclose(times, 1.6, atol=0.01))
    assert "stale camera:right_shoulder: 5" in res.output


def test_split_ends_the_episode_at_the_gap(recording: Path, tmp_path: Path) -> None:
    res = _ingest(recording, _config(tmp_path, "split"), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    eps = _episode_times(tmp_path / "ws")
    assert sorted(eps) == ["medicine_dropout-s00", "medicine_dropout-s01"]
    first, second = eps["medicine_dropout-s00"], eps["medicine_dropout-s01"]
    assert np.isclose(first[-1], 0.9, atol=0.01)  # 1.0 is its last frame, which has no next state for the action
    assert np.isclose(second[0], 1.6, atol=0.01)
    for t in (first, second):
        assert np.allclose(np.diff(t), 0.1)


def test_fail_names_the_stream_and_the_time(recording: Path, tmp_path: Path) -> None:
    res = _ingest(recording, _config(tmp_path, "fail"), tmp_path / "ws")
    assert res.exit_code == 3
    assert "camera:right_shoulder" in res.output and "1.100 s" in res.output and "stale_policy: fail" in res.output
    assert "Traceback" not in res.output


def test_a_marker_topic_splits_episodes(recording: Path, tmp_path: Path) -> None:
    res = _ingest(recording, _config(tmp_path, "drop", split=True), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    eps = _episode_times(tmp_path / "ws")
    assert len(eps) == 2
    first, second = (eps[k] for k in sorted(eps))
    assert first[-1] < MARKER_S <= second[0] < MARKER_S + 0.1


def test_force_redoes_a_finished_recording(recording: Path, tmp_path: Path) -> None:
    cfg = _config(tmp_path, "drop")
    ws = tmp_path / "ws"
    assert _ingest(recording, cfg, ws).exit_code == 0
    frames = next((ws / "episodes").iterdir()) / "frames.parquet"
    before = frames.stat().st_mtime_ns
    res = CliRunner().invoke(main, ["ingest", str(recording), "-c", str(cfg), "-w", str(ws), "--force"])
    assert res.exit_code == 0 and "done" in res.output
    assert frames.stat().st_mtime_ns != before

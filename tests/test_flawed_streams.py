"""Flawed streams (docs/sync.md): each flaw written on purpose into a copy of a synthetic recording.

The copy is made with the real writers (mcap-ros2-support for MCAP, rosbags for a ROS 1
bag): every message of the clean recording is decoded, passed through an ``edit`` that may
change, drop, repeat or retype it, and written again. The recordings are ``render=False`` (black images): only
stamps, sizes and values matter here. Each flaw goes through ``tapvla ingest`` end to end.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import cv2
import jsonschema
import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer
from rosbags.rosbag1 import Reader as Bag1Reader

from tapvla_convert.annotate import read_segments
from tapvla_convert.cli import main
from tapvla_convert.config import load_rig
from tapvla_convert.inspect import format_report, inspect_recording
from tapvla_convert.util.resources import data_dir
from tapvla_convert.stats import _episode_magnitudes
from tapvla_convert.synth import default_rig_path
from tapvla_convert.ingest.sync import clock_jumps, fill_zero_stamps, order_messages
from tapvla_convert.synth.writers import open_recording as open_bag
from tapvla_convert.synth.writers import typestore_for
from tapvla_convert.workspace import Workspace

sys.path.insert(0, str(Path(__file__).resolve().parent))

from realdata import real_file  # noqa: E402

S = 1_000_000_000
#: One message out: (topic, schema name, decoded message, log time).
Out = tuple[str, str, Any, int]
#: ``edit(topic, index on its topic, message, log time)`` -> the messages to write instead (None: unchanged).
Edit = Callable[[str, int, Any, int], Iterable[Out] | None]


def rewrite(src: Path, dst: Path, edit: Edit) -> Path:
    """Copy an MCAP recording (or a ROS 1 bag) message by message through ``edit``, with the real writers."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.suffix == ".bag":
        return _rewrite_bag(src, dst, edit)
    with open(src, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schema_text = {s.name: s.data.decode() for s in summary.schemas.values()}
        out: list[Out] = []
        seen: dict[str, int] = {}
        for schema, channel, record, msg in reader.iter_decoded_messages(log_time_order=True):
            k = seen.get(channel.topic, 0)
            seen[channel.topic] = k + 1
            log = record.log_time
            new = edit(channel.topic, k, msg, log)
            out.extend([(channel.topic, schema.name, msg, log)] if new is None else new)
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
    with open(dst, "wb") as f:
        w = Writer(f)
        registered: dict[str, Any] = {}
        for topic, name, msg, log in sorted(out, key=lambda o: o[3]):
            if name not in registered:
                registered[name] = w.register_msgdef(name, schema_text[name])
            w.write_message(topic, registered[name], msg, log_time=log, publish_time=log)
        for name, data in metadata:
            w.add_metadata(name, data)
        w.finish()
    return dst


def _rewrite_bag(src: Path, dst: Path, edit: Edit) -> Path:
    """The same for a ROS 1 bag, through rosbags' reader and writer (the synthetic recorder's type store)."""
    store = typestore_for("bag")
    out: list[Out] = []
    seen: dict[str, int] = {}
    with Bag1Reader(src) as reader:
        for conn, log, raw in reader.messages():
            msg = store.deserialize_ros1(raw, conn.msgtype)
            k = seen.get(conn.topic, 0)
            seen[conn.topic] = k + 1
            new = edit(conn.topic, k, msg, log)
            out.extend([(conn.topic, conn.msgtype, msg, log)] if new is None else new)
    with open_bag(dst, "bag") as w:
        for topic, name, msg, log in sorted(out, key=lambda o: o[3]):
            w.write(topic, name, msg, log)
    return dst


def stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * S + int(msg.header.stamp.nanosec)


def set_stamp(msg: Any, ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(ns), S)


@pytest.fixture(scope="module")
def clean(synth_recording) -> Path:  # type: ignore[no-untyped-def]
    return synth_recording("medicine", "full", render=False).path


def rig(tmp: Path, **changes: Any) -> Path:
    """The shipped rig config with ``section__key=value`` changes (``tactile__silent_policy`` sets every sensor)."""
    data = yaml.safe_load(default_rig_path().read_text())
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        node = data.setdefault(section, {})
        for part in node if isinstance(node, list) else [node]:
            part[key] = value
    path = tmp / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def ingest(recording: Path, cfg: Path, ws: Path) -> Any:
    res = CliRunner().invoke(main, ["ingest", str(recording), "-c", str(cfg), "-w", str(ws)])
    assert "Traceback" not in res.output
    return res


def manifest(ws: Path) -> dict[str, Any]:
    """The one ingest manifest of a workspace, checked against the workspace schema."""
    (m,) = Workspace.open(ws).manifests("ingest")
    schema = json.loads((data_dir("schemas") / "workspace.schema.json").read_text())
    jsonschema.validate(m, {**schema, "$ref": "#/$defs/ingest_manifest"})
    return m


def frames(ws: Path) -> dict[str, dict[str, list[Any]]]:
    w = Workspace.open(ws)
    return {e: w.frames(e).to_pydict() for e in w.episodes()}


@pytest.fixture(scope="module")
def clean_ws(clean: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("clean")
    res = ingest(clean, rig(tmp), tmp / "ws")
    assert res.exit_code == 0, res.output
    return tmp / "ws"


@pytest.fixture(scope="module", params=["mcap", pytest.param("bag", marks=pytest.mark.slow)])  # bag: CI (.ci/run) only
def clean_of_fmt(request: pytest.FixtureRequest, synth_recording, clean_ws: Path,  # type: ignore[no-untyped-def]
                 tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A clean recording in each format, and its ingested workspace."""
    if request.param == "mcap":
        return synth_recording("medicine", "full", render=False).path, clean_ws
    rec = synth_recording("medicine", "full", fmt="bag", render=False).path
    tmp = tmp_path_factory.mktemp("clean_bag")
    res = ingest(rec, rig(tmp), tmp / "ws")
    assert res.exit_code == 0, res.output
    return rec, tmp / "ws"


def flawed(clean: Path, tmp: Path, edit: Edit) -> Path:
    """A flawed copy of ``clean`` under ``tmp``, with the same file name (the task comes from it)."""
    return rewrite(clean, tmp / "flawed" / clean.name, edit)


# --------------------------------------------------------------------------- topics and types

def test_a_renamed_topic_fails_before_any_work_suggesting_the_new_name(clean: Path, tmp_path: Path) -> None:
    old, new = "/camera_left/color/image_raw/compressed", "/camera_left/image_raw/compressed"
    rec = flawed(clean, tmp_path, lambda t, k, m, log: [(new, "sensor_msgs/msg/CompressedImage", m, log)] if t == old else None)
    res = ingest(rec, rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 3
    assert f"topic {old} (camera:left_shoulder) is missing (did you mean {new}?)" in res.output
    assert "The recording has:" in res.output and f"{new}  [sensor_msgs/msg/CompressedImage" in res.output
    assert not (tmp_path / "ws" / "episodes").exists() or not any((tmp_path / "ws" / "episodes").iterdir())


@pytest.mark.parametrize("topic, found, expected", [
    ("/camera_left/color/image_raw/compressed", "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    ("/joint_states", "std_msgs/msg/Float64", "sensor_msgs/msg/JointState"),
])
def test_a_wrong_message_type_fails_naming_topic_and_both_types(clean: Path, tmp_path: Path, topic: str, found: str,
                                                                 expected: str) -> None:
    donor = {"sensor_msgs/msg/Image": "/camera_wrist/color/image_raw", "std_msgs/msg/Float64": "/teleop/gripper_command"}[found]

    def edit(t: str, k: int, m: Any, log: int) -> Iterable[Out] | None:
        if t == topic:
            return []
        if t == donor:
            return [(t, found, m, log), (topic, found, m, log + 1)]
        return None

    rec = flawed(clean, tmp_path, edit)
    res = ingest(rec, rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 3
    assert f"topic {topic}" in res.output and f"has type {found}, the config expects {expected}" in res.output
    assert "none of the 1 recording(s) can be ingested" in res.output  # refused by the preflight, before any work


# --------------------------------------------------------------------------- image size

def test_a_raw_image_changing_size_fails_at_the_first_changed_frame(clean: Path, tmp_path: Path) -> None:
    at: list[int] = []

    def edit(t: str, k: int, m: Any, log: int) -> None:
        if t == "/camera_wrist/color/image_raw" and k >= 30:
            at.append(log)
            m.height, m.width = m.height // 2, m.width // 2
            m.step = m.width * 3
            m.data = bytes(m.height * m.step)

    res = ingest(flawed(clean, tmp_path, edit), rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 3
    out = res.output.replace("\n", "")
    assert "topic /camera_wrist/color/image_raw at log time" in out and "images change size from 424x240" in out
    assert "to 212x120" in out and "an episode cannot mix image sizes" in out
    log = int(out.split("topic /camera_wrist/color/image_raw at log time ")[1].split()[0])
    assert log in at[:2]  # the first changed message a frame uses (a 15 Hz camera on a 10 Hz grid)


def test_a_compressed_image_changing_size_fails_too(clean: Path, tmp_path: Path) -> None:
    small = cv2.imencode(".jpg", np.zeros((120, 160, 3), np.uint8))[1].tobytes()

    def edit(t: str, k: int, m: Any, log: int) -> None:
        if t == "/camera_left/color/image_raw/compressed" and k >= 60:
            m.data = small

    res = ingest(flawed(clean, tmp_path, edit), rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 3
    assert "camera:left_shoulder images change size" in res.output and "to 160x120" in res.output



def test_a_jpeg_declaring_a_huge_size_is_refused_at_ingest(clean: Path, tmp_path: Path) -> None:
    jpeg = bytearray(cv2.imencode(".jpg", np.zeros((120, 160, 3), np.uint8))[1].tobytes())
    sof = jpeg.index(b"\xff\xc0")  # baseline start-of-frame: length, precision, height, width
    jpeg[sof + 5:sof + 9] = (20000).to_bytes(2, "big") + (20000).to_bytes(2, "big")  # 400 MP, in a 1 KB file

    def edit(t: str, k: int, m: Any, log: int) -> None:
        if t == "/camera_left/color/image_raw/compressed" and 40 <= k < 50:  # some of them a frame uses
            m.data = bytes(jpeg)

    res = ingest(flawed(clean, tmp_path, edit), rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 3
    assert "camera:left_shoulder image declares 20000x20000 pixels" in res.output and "damaged" in res.output


# --------------------------------------------------------------------------- a silent tactile sensor

SILENT = (1.5, 2.2)  # s after the first gel message: the left gel sends nothing


def _silence(first: list[int], window: tuple[float, float]) -> Edit:
    def edit(t: str, k: int, m: Any, log: int) -> Iterable[Out] | None:
        if t == "/gelsight_left/image_raw":
            first.append(first[0] if first else stamp_ns(m))
            if window[0] * S < stamp_ns(m) - first[0] < window[1] * S:
                return []
        return None
    return edit


@pytest.fixture(scope="module")
def silent_left(clean: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    first: list[int] = []
    rec = rewrite(clean, tmp_path_factory.mktemp("silent") / clean.name, _silence(first, SILENT))
    return rec, first[0]


def test_silent_tactile_split_ends_the_episode_at_the_gap(silent_left: tuple[Path, int], tmp_path: Path) -> None:
    rec, g0 = silent_left
    res = ingest(rec, rig(tmp_path), tmp_path / "ws")  # split is the default
    assert res.exit_code == 0, res.output
    eps = frames(tmp_path / "ws")
    assert len(eps) == 2
    for f in eps.values():
        t = (np.asarray(f["timestamp_ns"]) - g0) / S
        assert not np.any((t > SILENT[0] + 0.05) & (t < SILENT[1] - 0.05))
        assert np.allclose(np.diff(t), 0.1, atol=1e-6)
    assert "stale tactile:left" in res.output


def _ingest_dropping_nothing(rec: Path, policy: str, clean_ws: Path, tmp_path: Path) -> tuple[Any, dict[str, list[Any]]]:
    """Ingest with ``silent_policy`` ``policy``; the one episode keeps as many frames as the clean recording's."""
    res = ingest(rec, rig(tmp_path, tactile__silent_policy=policy), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    (f,) = frames(tmp_path / "ws").values()
    (c,) = frames(clean_ws).values()
    assert len(f["frame_index"]) == len(c["frame_index"])  # nothing dropped
    return res, f


def test_silent_tactile_hold_keeps_the_last_image_and_counts(silent_left: tuple[Path, int], clean_ws: Path,
                                                              tmp_path: Path) -> None:
    rec, g0 = silent_left
    res, f = _ingest_dropping_nothing(rec, "hold", clean_ws, tmp_path)
    st = np.asarray(f["stamp_ns.left"])
    held = np.asarray(f["timestamp_ns"]) - st > 0.05 * S  # older than the tolerance: a held image
    n = int(manifest(tmp_path / "ws")["issues"]["tactile:left: silent, last image held"])
    assert n >= 5 and held.sum() == n
    (last,) = set(st[held])  # one image, the last before the silence
    assert (last - g0) / S < SILENT[0] and not np.any((st > last) & (st < g0 + SILENT[1] * S))
    assert f"tactile:left: silent, last image held: {n}" in res.output


def test_silent_tactile_invalid_zeroes_the_field_and_flags_the_frames(silent_left: tuple[Path, int], clean_ws: Path,
                                                                     tmp_path: Path) -> None:
    rec, g0 = silent_left
    res, f = _ingest_dropping_nothing(rec, "invalid", clean_ws, tmp_path)
    valid = np.asarray(f["tactile_valid.left"])
    t = (np.asarray(f["timestamp_ns"]) - g0) / S
    assert not valid[(t > SILENT[0] + 0.06) & (t < SILENT[1] - 0.06)].any()
    assert valid[(t < SILENT[0] - 0.06) | (t > SILENT[1] + 0.06)].all()
    assert np.all(np.asarray(f["shear.left"])[~valid] == 0)
    assert all(f["tactile_valid.right"])
    assert manifest(tmp_path / "ws")["issues"]["tactile:left: silent, frames marked invalid (tactile_valid false)"] == int((~valid).sum())
    # The stats leave those frames out; annotate draws nothing for the left finger there (its cells come first).
    ws = Workspace.open(tmp_path / "ws")
    cfg = load_rig(ws.rig_path())
    (eid,) = ws.episodes()
    cells = 6 * 8
    assert _episode_magnitudes(ws, cfg, eid, "medicine").size == cells * (int(valid.sum()) + valid.size)
    for args in (["stats", "-w", str(ws.root)], ["annotate", "-w", str(ws.root), "--no-preview"]):
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 0, res.output
    for cam in cfg.cameras:
        segs = read_segments(ws, eid, cam.name)
        drawn_left = np.array([np.any(segs[k].cell < cells) for k in range(valid.size)])
        assert not drawn_left[~valid].any()
        assert drawn_left[valid].any() or cam.name == "wrist"  # the wrist view sees the gels edge-on


# --------------------------------------------------------------------------- stamps

def test_duplicate_and_out_of_order_stamps_are_repaired_and_counted(clean_of_fmt: tuple[Path, Path], tmp_path: Path) -> None:
    clean, clean_ws = clean_of_fmt
    def edit(t: str, k: int, m: Any, log: int) -> Iterable[Out] | None:
        if t == "/joint_states" and k % 10 == 3:
            return [(t, "sensor_msgs/msg/JointState", m, log), (t, "sensor_msgs/msg/JointState", m, log + 1000)]
        if t == "/franka_gripper/joint_states" and k % 20 == 5:
            return [(t, "sensor_msgs/msg/JointState", m, log + 50_000_000)]  # recorded after the next one (30 Hz)
        return None

    res = ingest(flawed(clean, tmp_path, edit), rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    issues = manifest(tmp_path / "ws")["issues"]
    n_joint = len(range(3, 439, 10))
    assert issues["joint_state: duplicate stamps (first kept)"] == n_joint
    assert issues["gripper.width: out-of-order stamps (sorted by stamp)"] == len(range(5, 131, 20))
    (f,) = frames(tmp_path / "ws").values()
    (c,) = frames(clean_ws).values()
    assert f["joint_positions"] == c["joint_positions"] and f["gripper_width"] == c["gripper_width"]
    assert f"joint_state: duplicate stamps (first kept): {n_joint}" in res.output


def test_zero_header_stamps_fall_back_to_the_log_time(clean_of_fmt: tuple[Path, Path], tmp_path: Path) -> None:
    clean, clean_ws = clean_of_fmt
    def edit(t: str, k: int, m: Any, log: int) -> None:
        if t == "/joint_states" and k % 7 == 0:
            set_stamp(m, 0)

    res = ingest(flawed(clean, tmp_path, edit), rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    n = len(range(0, 439, 7))
    assert manifest(tmp_path / "ws")["issues"]["joint_state: header stamp 0 (log time less the stream's latency used)"] == n
    (f,) = frames(tmp_path / "ws").values()
    (c,) = frames(clean_ws).values()
    assert f["timestamp_ns"] == c["timestamp_ns"]
    # Filled stamps are off by the latency jitter only: the joints move little in a few ms.
    assert np.allclose(f["joint_positions"], c["joint_positions"], atol=2e-3)


def test_a_clock_jump_fails_the_recording_saying_where(clean: Path, tmp_path: Path) -> None:
    at: list[int] = []

    def edit(t: str, k: int, m: Any, log: int) -> None:
        if t == "/joint_states" and k >= 200:
            at.append(log)
            set_stamp(m, stamp_ns(m) + 5 * S)  # an NTP step on the robot's PC

    res = ingest(flawed(clean, tmp_path, edit), rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 3
    out = res.output.replace("\n", "")
    assert "topic /joint_states (joint_state): the header clock steps by +5.000 s" in out
    assert f"at message 200 (log time {at[0]} ns)" in out and "stamp: log" in out


def test_a_late_message_is_not_a_clock_jump_but_a_lasting_step_is() -> None:
    log = np.arange(40, dtype=np.int64) * 10_000_000 + 5 * S
    stamps = log - 3_000_000
    late = stamps.copy()
    late[20] -= 3 * S  # delivered 3 s late once (a /rosout line, a pose from an old scan)
    assert clock_jumps(late, log, S) == []
    stepped = stamps.copy()
    stepped[20:] += 5 * S
    (jump,) = clock_jumps(stepped, log, S)
    assert (jump.index, jump.log_ns, jump.step_ns) == (20, int(log[20]), 5 * S)


def test_order_messages_sorts_drops_repeats_and_invalid_values() -> None:
    stamps = np.array([10, 30, 20, 30, 40, 50], dtype=np.int64)
    valid = np.array([True, True, True, True, False, True])
    o = order_messages(stamps, valid)
    assert o.stamps.tolist() == [10, 20, 30, 50] and o.order.tolist() == [0, 2, 1, 5]
    assert (o.out_of_order, o.duplicates, o.invalid, o.first_invalid_ns) == (1, 1, 1, 40)  # 20 after 30; 30 again
    filled, n = fill_zero_stamps(np.array([0, 95, 195, 0]), np.array([5, 100, 200, 305]))
    assert n == 2 and filled.tolist() == [0, 95, 195, 300]


# --------------------------------------------------------------------------- values

def test_nan_joint_values_make_their_frames_stale_with_the_first_time(clean: Path, clean_ws: Path, tmp_path: Path) -> None:
    def edit(t: str, k: int, m: Any, log: int) -> None:
        if t == "/joint_states" and 150 <= k < 190:
            pos = list(m.position)
            pos[3] = float("nan") if k % 2 else float("inf")
            m.position = pos

    res = ingest(flawed(clean, tmp_path, edit), rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    mf = manifest(tmp_path / "ws")
    (key,) = [k for k in mf["issues"] if k.startswith("joint_state: NaN or infinite values")]
    assert mf["issues"][key] == 40 and "first at 1." in key
    assert mf["dropped"]["stale joint_state"] >= 2
    f = [np.asarray(e["joint_positions"]) for e in frames(tmp_path / "ws").values()]
    assert all(np.isfinite(q).all() for q in f)
    (c,) = frames(clean_ws).values()
    assert sum(len(q) for q in f) < len(c["frame_index"])


def test_a_gripper_that_never_closes_is_warned_about(clean: Path, tmp_path: Path) -> None:
    def edit(t: str, k: int, m: Any, log: int) -> None:
        if t == "/teleop/gripper_command":
            m.data = 0.0

    res = ingest(flawed(clean, tmp_path, edit), rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    (ep,) = manifest(tmp_path / "ws")["episodes"]
    assert ep["warnings"] and "no grasp: the gripper never closed" in ep["warnings"][0]
    assert "no grasp" in res.output and "tactile base was never reset" in res.output
    (f,) = frames(tmp_path / "ws").values()
    assert not any(f["grasped"]) and not any(f["base_reset.left"][1:])


# --------------------------------------------------------------------------- episode length

def test_an_episode_shorter_than_the_minimum_is_refused_and_the_others_go_on(clean: Path, tmp_path: Path) -> None:
    first: list[int] = []
    rec = flawed(clean, tmp_path, _silence(first, (3.6, 3.8)))  # a short tail after the silence
    res = ingest(rec, rig(tmp_path), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    mf = manifest(tmp_path / "ws")
    (reason,) = [k for k in mf["issues"] if "refused" in k]
    assert "frames < sync.min_episode_frames 10" in reason
    assert len(mf["episodes"]) == 1 and mf["episodes"][0]["frames"] >= 30
    assert any(k.startswith("episode shorter than 10 frames") for k in mf["dropped"])


def test_a_recording_with_no_long_enough_episode_fails_with_the_reason(clean: Path, tmp_path: Path) -> None:
    res = ingest(clean, rig(tmp_path, sync__min_episode_frames=500), tmp_path / "ws")
    assert res.exit_code == 3
    assert "no episode of at least 500 frames (sync.min_episode_frames)" in res.output


# --------------------------------------------------------------------------- inspect

def test_inspect_reports_each_stamp_and_size_flaw_with_where(clean: Path, tmp_path: Path) -> None:
    def edit(t: str, k: int, m: Any, log: int) -> Iterable[Out] | None:
        if t == "/joint_states" and k >= 200:
            set_stamp(m, stamp_ns(m) + 5 * S)
        if t == "/franka_gripper/joint_states" and k % 20 == 5:
            return [(t, "sensor_msgs/msg/JointState", m, log + 50_000_000)]
        if t == "/teleop/gripper_command" and k == 7:
            return [(t, "std_msgs/msg/Float64", m, log), (t, "std_msgs/msg/Float64", m, log)]
        if t == "/camera_left/color/camera_info" and k % 9 == 0:
            set_stamp(m, 0)
        if t == "/camera_wrist/color/image_raw" and k >= 40:
            m.height, m.width = m.height // 2, m.width // 2
            m.step, m.data = m.width * 3, bytes(m.height * m.width * 3)
        return None

    text = format_report(inspect_recording(flawed(clean, tmp_path, edit)))
    notes = text.split("Notes:")[1]
    assert "/joint_states: the header clock steps against the log clock by +5.000 s at " in notes
    assert "(message 200): a clock jump" in notes
    assert f"/franka_gripper/joint_states: {len(range(5, 131, 20))} messages are stamped before one logged earlier" in notes
    assert "/teleop/gripper_command: 1 messages share a log time with the previous one" in notes
    assert f"/camera_left/color/camera_info: {len(range(0, 129, 9))} of 129 header stamps are zero" in notes
    assert "/camera_wrist/color/image_raw: image size changes from 424x240" in notes and "to 212x120 (message" in notes


FLAW_WORDS = ("clock jump", "out of order", "image size changes")


def test_inspect_finds_no_flaw_in_a_clean_recording(clean: Path) -> None:
    notes = format_report(inspect_recording(clean)).partition("Notes:")[2]
    assert not [w for w in FLAW_WORDS if w in notes]


@pytest.mark.parametrize("name", ["ros2_nav2_turtlebot.mcap", "ros1_turtlesim_example.bag"])
def test_late_messages_in_real_recordings_are_not_clock_jumps(name: str) -> None:
    # /amcl_pose (stamped with its scan, published seconds later) and /rosout (lines from other nodes)
    # have a latency that wanders by seconds and comes back: not a step of the clock.
    path = real_file(name)
    assert "clock jump" not in format_report(inspect_recording(path))


# --------------------------------------------------------------------------- grid start

def test_a_grid_from_the_first_message_drops_the_frames_before_every_stream_is_present(clean: Path, clean_ws: Path,
                                                                                     tmp_path: Path) -> None:
    res = ingest(clean, rig(tmp_path, sync__start="first_message"), tmp_path / "ws")
    assert res.exit_code == 0, res.output
    (early,) = frames(tmp_path / "ws").values()
    (ref,) = frames(clean_ws).values()
    t, t_ref = np.asarray(early["timestamp_ns"]), np.asarray(ref["timestamp_ns"])
    assert np.all(np.diff(t) == 100_000_000)  # still the exact grid
    mf = manifest(tmp_path / "ws")
    assert sum(v for k, v in mf["dropped"].items() if k.startswith("stale ")) >= 1  # the lead-in, by stale_policy
    # The grid starts earlier, at the first message of any stream, so its phase differs; the kept frames cover the
    # same span as the default grid's within one frame.
    assert abs(int(t[0]) - int(t_ref[0])) < 100_000_000 and abs(int(t[-1]) - int(t_ref[-1])) < 100_000_000

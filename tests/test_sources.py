"""The recording readers: real files from real ROS tools, and small synthetic ones written here."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import yaml
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import IndexType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.typesys import get_types_from_msg
from rosbags.typesys.store import Typestore

from tapvla_convert.errors import RecordingError
from tapvla_convert.msgs import msg_dir
from tapvla_convert.sources import (
    McapRecording,
    MergedRecording,
    Recording,
    RosbagsRecording,
    TopicInfo,
    compressed_bytes,
    compressed_format,
    decode_image,
    field_value,
    open_recording,
    stamp_of,
)
from tapvla_convert.sources.mcap_scan import Span, SpanTable
from tapvla_convert.synth.messages import Messages
from tapvla_convert.synth.writers import typestore_for
from tapvla_convert.synth.writers import open_recording as write_recording

sys.path.insert(0, str(Path(__file__).resolve().parent))

from realdata import real_file  # noqa: E402

# --------------------------------------------------------------------------- real files

# The real files are found by tests/realdata.py: skipped when absent, failed under TAPVLA_REQUIRE_REAL_DATA=1.
needs_real = pytest.mark.usefixtures("real_data")

TURTLESIM = {  # what the ROS 1 bags hold (the README names /turtle1/pose, /tf, /tf_static, /rosout, cmd_vel)
    "/rosout": ("rosgraph_msgs/msg/Log", 10),
    "/tf": ("tf/msg/tfMessage", 2688),
    "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
    "/turtle1/cmd_vel": ("geometry_msgs/msg/Twist", 357),
    "/turtle1/color_sensor": ("turtlesim/msg/Color", 1351),
    "/turtle1/pose": ("turtlesim/msg/Pose", 1344),
    "/turtle2/cmd_vel": ("geometry_msgs/msg/Twist", 208),
    "/turtle2/color_sensor": ("turtlesim/msg/Color", 1344),
    "/turtle2/pose": ("turtlesim/msg/Pose", 1344),
}
TALKER = {  # README: /topic std_msgs/String x10, /rosout, /parameter_events
    "/topic": ("std_msgs/msg/String", 10),
    "/rosout": ("rcl_interfaces/msg/Log", 10),
    "/parameter_events": ("rcl_interfaces/msg/ParameterEvent", 0),
}
NAV2 = {  # README: /odom x2639, /tf x5422, /tf_static, /amcl_pose, about 97 s
    "/odom": ("nav_msgs/msg/Odometry", 2639),
    "/tf": ("tf2_msgs/msg/TFMessage", 5422),
    "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
    "/amcl_pose": ("geometry_msgs/msg/PoseWithCovarianceStamped", 135),
}
# name -> (relative path, kind, topics, first log ns, last log ns)
REAL_FILES = {
    "ros1": ("ros1_turtlesim_example.bag", RosbagsRecording, TURTLESIM, 1396293887844783943, 1396293909544870199),
    "ros1_lz4": ("ros1_turtlesim_example_lz4.bag", RosbagsRecording, TURTLESIM, 1396293887844783943, 1396293909544870199),
    "rosbag2_mcap": ("ros2_talker_mcap", McapRecording, TALKER, 1585866235112411371, 1585866239643508139),
    "rosbag2_sqlite3": ("ros2_talker_sqlite3", RosbagsRecording, TALKER, 1585866235112411371, 1585866239643508139),
    "db3": ("ros2_talker_sqlite3/talker.db3", RosbagsRecording, TALKER, 1585866235112411371, 1585866239643508139),
    "mcap_in_folder": ("ros2_talker_mcap/talker.mcap", McapRecording, TALKER, 1585866235112411371, 1585866239643508139),
    "nav2": ("ros2_nav2_turtlebot.mcap", McapRecording, NAV2, 1778234353382747000, 1778234450738043000),
}


@needs_real
@pytest.mark.parametrize("name", sorted(REAL_FILES))
def test_real_recording_topics_times_and_every_message(name: str) -> None:
    rel, cls, expected, first, last = REAL_FILES[name]
    with open_recording(real_file(rel)) as rec:
        assert isinstance(rec, cls) and isinstance(rec, Recording)
        topics = rec.topics()
        assert {t: (i.msgtype, i.count) for t, i in topics.items()} == expected
        assert (rec.start_ns, rec.end_ns) == (first, last)
        seen: dict[str, list[int]] = {t: [] for t in topics}
        previous = 0
        for m in rec.messages(list(topics)):  # every message decodes, in log-time order
            assert m.log_ns >= previous
            previous = m.log_ns
            assert m.msgtype == expected[m.topic][0]
            assert m.stamp_ns == stamp_of(m.msg)
            seen[m.topic].append(m.log_ns)
        for t, info in topics.items():
            assert len(seen[t]) == info.count
            if info.count:
                assert (info.first_log_ns, info.last_log_ns) == (seen[t][0], seen[t][-1])
            else:
                assert info.first_log_ns is info.last_log_ns is None
        # stamps() reads header stamps without decoding; it must agree with the decoded messages
        decoded = [(m.topic, m.stamp_ns, m.log_ns) for m in rec.messages(list(topics))]
        assert [(s.topic, s.stamp_ns, s.log_ns) for s in rec.stamps(list(topics))] == decoded


@needs_real
def test_real_readme_numbers() -> None:
    """The counts the README gives, read back."""
    with open_recording(real_file("ros2_nav2_turtlebot.mcap")) as rec:
        assert rec.topics()["/odom"].count == 2639
        assert rec.topics()["/tf"].count == 5422
        assert 96.0 < (rec.end_ns - rec.start_ns) / 1e9 < 98.0
    for rel in ("ros2_talker_mcap", "ros2_talker_sqlite3"):
        with open_recording(real_file(rel)) as rec:
            assert rec.topics()["/topic"] == TopicInfo("/topic", "std_msgs/msg/String", 10, 1585866235112609068, 1585866239643508139)
            texts = [m.msg.data for m in rec.messages(["/topic"])]
            assert texts == [f"Hello, world! {i}" for i in range(10)]
    for rel in ("ros1_turtlesim_example.bag", "ros1_turtlesim_example_lz4.bag"):
        with open_recording(real_file(rel)) as rec:
            assert {"/turtle1/pose", "/tf", "/tf_static", "/rosout", "/turtle1/cmd_vel"} <= set(rec.topics())
            assert rec.topics()["/tf"].msgtype == "tf/msg/tfMessage"
            assert 21.6 < (rec.end_ns - rec.start_ns) / 1e9 < 21.8


@needs_real
def test_real_values_decode_in_both_shapes() -> None:
    with open_recording(real_file("ros2_nav2_turtlebot.mcap")) as rec:
        odom = next(rec.messages(["/odom"]))
        assert odom.stamp_ns == 928_800_000_000  # simulation time, not the recorder's clock
        assert field_value(odom.msg, "header.frame_id") == "odom"
        assert field_value(odom.msg, "pose.pose.position.x") == pytest.approx(-2.8019166340612314)
        assert field_value(odom.msg, "pose.covariance").shape == (36,)
        tf = next(rec.messages(["/tf"]))
        assert field_value(tf.msg, "transforms[0].child_frame_id") == "base_link"
        assert stamp_of(tf.msg) is None and tf.stamp_ns is None
    with open_recording(real_file("ros1_turtlesim_example.bag")) as rec:
        pose = next(rec.messages(["/turtle1/pose"]))
        assert pose.stamp_ns is None and isinstance(field_value(pose.msg, "x"), float)
        log = next(rec.messages(["/rosout"]))
        assert log.stamp_ns is not None and abs(log.stamp_ns - log.log_ns) < 1_000_000_000


@needs_real
def test_real_sqlite3_bad_stored_definition_falls_back_to_stock() -> None:
    """rosbag2's test bag stores a truncated definition of rcl_interfaces/Log ('uint8 level')."""
    with open_recording(real_file("ros2_talker_sqlite3")) as rec:
        logs = list(rec.messages(["/rosout"]))
        assert len(logs) == 10 and logs[0].msg.name == "minimal_publisher"
        assert any("rcl_interfaces/msg/Log" in n for n in rec.notes)


# --------------------------------------------------------------------------- synthetic recordings

T0 = 1_700_000_000_000_000_000
DT = 33_000_000
SUFFIX = {"mcap": ".mcap", "bag": ".bag"}
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
K = np.array([[600.0, 0.0, 320.5], [0.0, 601.0, 240.5], [0.0, 0.0, 1.0]])


def rgb(i: int, h: int = 6, w: int = 7) -> np.ndarray:
    """A deterministic, non-symmetric RGB image (channel or axis swaps would show)."""
    return ((np.arange(h * w * 3, dtype=np.uint16).reshape(h, w, 3) * 5 + 11 * i) % 256).astype(np.uint8)


def pose(i: int) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = [0.3 + 0.01 * i, -0.1, 0.5]
    m[0, 1], m[1, 0] = 0.2, -0.2
    return m


def png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image[:, :, ::-1])
    assert ok
    return buf.tobytes()


def jpeg(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", image[:, :, ::-1])
    assert ok
    return buf.tobytes()


def write_sample(path: Path, fmt: str, frames: int = 3, metadata: dict[str, str] | None = None) -> Path:
    """Every kind of stream the converter reads, ``frames`` messages each, log time = stamp + latency."""
    m = Messages(fmt)
    with write_recording(path, fmt, metadata if metadata is not None else {"task": "wipe"}) as w:
        for i in range(frames):
            t = T0 + i * DT
            w.write("/camera/color/image_raw", "sensor_msgs/msg/Image", m.image(t, "cam", rgb(i), "rgb8"), t + 1_000_000)
            w.write("/camera/bgr", "sensor_msgs/msg/Image", m.image(t, "cam", np.ascontiguousarray(rgb(i)[:, :, ::-1]), "bgr8"), t + 1_100_000)
            w.write("/camera/mono", "sensor_msgs/msg/Image", m.image(t, "cam", rgb(i)[:, :, 0].copy(), "mono8"), t + 1_200_000)
            w.write("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", m.camera_info(t, "cam", 7, 6, K, [0.1, 0, 0, 0, 0]), t + 1_300_000)
            w.write("/wrist/image_raw/compressed", "sensor_msgs/msg/CompressedImage", m.compressed_image(t, "wrist", jpeg(rgb(i, 16, 16))), t + 2_000_000)
            w.write("/gelsight/image_raw/compressed", "sensor_msgs/msg/CompressedImage", m.compressed_image(t, "gel", png(rgb(i)), "png"), t + 2_100_000)
            w.write("/joint_states", "sensor_msgs/msg/JointState", m.joint_state(t, JOINTS, np.arange(7) * 0.1 + i), t + 3_000_000)
            w.write(
                "/franka_state_controller/franka_states",
                "franka_msgs/msg/FrankaState",
                m.franka_state(t, np.arange(7) * 0.2 + i, np.zeros(7), pose(i), tau_J=np.full(7, 0.5)),
                t + 3_100_000,
            )
            w.write("/gripper/command", "std_msgs/msg/Float64", m.float64(0.25 * i), t + 4_000_000)
            w.write("/tf", "tf2_msgs/msg/TFMessage", m.tf_message([(t, "world", "hand", [0.1, 0.2, 0.3 + i], [0, 0, 0, 1])]), t + 5_000_000)
    return path


@pytest.fixture(params=["mcap", "bag"])
def sample(request: pytest.FixtureRequest, tmp_path: Path) -> tuple[str, Path]:
    fmt = request.param
    return fmt, write_sample(tmp_path / f"sample{SUFFIX[fmt]}", fmt)


def test_synthetic_topics_order_and_metadata(sample: tuple[str, Path]) -> None:
    fmt, path = sample
    with open_recording(path) as rec:
        topics = rec.topics()
        assert topics["/joint_states"] == TopicInfo("/joint_states", "sensor_msgs/msg/JointState", 3, T0 + 3_000_000, T0 + 2 * DT + 3_000_000)
        assert topics["/franka_state_controller/franka_states"].msgtype == "franka_msgs/msg/FrankaState"
        assert rec.metadata() == {"task": "wipe"}
        assert rec.start_ns == T0 + 1_000_000 and rec.end_ns == T0 + 2 * DT + 5_000_000
        logs = [m.log_ns for m in rec.messages(list(topics))]
        assert logs == sorted(logs) and len(logs) == sum(i.count for i in topics.values())
        two = [(m.topic, m.stamp_ns) for m in rec.messages(["/tf", "/joint_states"])]
        assert two == [(t, T0 + i * DT if t == "/joint_states" else None) for i in range(3) for t in ("/joint_states", "/tf")]
        with pytest.raises(RecordingError, match="no topic '/nope'.*/joint_states"):
            rec.messages(["/nope"])


def test_synthetic_images_round_trip(sample: tuple[str, Path]) -> None:
    _, path = sample
    with open_recording(path) as rec:
        for m in rec.messages(["/camera/color/image_raw", "/camera/bgr", "/camera/mono"]):
            i = (m.stamp_ns - T0) // DT
            want = rgb(i) if m.topic != "/camera/mono" else rgb(i)[:, :, 0]
            got = decode_image(m.msg, m.topic)
            assert got.dtype == np.uint8 and got.flags.c_contiguous and got.flags.writeable
            np.testing.assert_array_equal(got, want)
        for m in rec.messages(["/gelsight/image_raw/compressed"]):
            i = (m.stamp_ns - T0) // DT
            np.testing.assert_array_equal(decode_image(m.msg), rgb(i))  # PNG is lossless
            assert compressed_format(m.msg) == "png" and compressed_bytes(m.msg) == png(rgb(i))
        for m in rec.messages(["/wrist/image_raw/compressed"]):
            i = (m.stamp_ns - T0) // DT
            data = jpeg(rgb(i, 16, 16))
            assert compressed_bytes(m.msg) == data  # the recording's own bytes, not re-encoded
            assert compressed_format(m.msg) == "jpeg"
            expected = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            np.testing.assert_array_equal(decode_image(m.msg), expected)


def test_synthetic_fields(sample: tuple[str, Path]) -> None:
    fmt, path = sample
    with open_recording(path) as rec:
        js = list(rec.messages(["/joint_states"]))
        assert field_value(js[1].msg, "name") == JOINTS
        np.testing.assert_allclose(field_value(js[1].msg, "position"), np.arange(7) * 0.1 + 1)
        assert field_value(js[2].msg, "position[6]") == pytest.approx(2.6)
        assert field_value(js[0].msg, "header.stamp.sec") == T0 // 1_000_000_000
        cmd = [field_value(m.msg, "data") for m in rec.messages(["/gripper/command"])]
        assert cmd == [0.0, 0.25, 0.5]
        info = next(rec.messages(["/camera/color/camera_info"]))
        np.testing.assert_allclose(field_value(info.msg, "K" if fmt == "bag" else "k"), K.reshape(-1))
        tf = list(rec.messages(["/tf"]))
        assert field_value(tf[2].msg, "transforms[0].transform.translation.z") == pytest.approx(2.3)
        assert field_value(tf[2].msg, "transforms[0].child_frame_id") == "hand"
        with pytest.raises(RecordingError, match=r"field path 'positon'.*no field 'positon'.*position"):
            field_value(js[0].msg, "positon", "x.mcap: /joint_states")
        with pytest.raises(RecordingError, match=r"index \[7\] out of range.*7 entries"):
            field_value(js[0].msg, "position[7]")


def test_franka_state_decodes_with_upper_case_fields(sample: tuple[str, Path]) -> None:
    """ROS 1 field names (O_T_EE, tau_J; a ROS 2 .msg parser such as mcap-ros2-support's rejects them) decode
    from the file's own schema, with no note of a fallback: rosbags is the one decoder."""
    fmt, path = sample
    with open_recording(path) as rec:
        states = list(rec.messages(["/franka_state_controller/franka_states"]))
        assert len(states) == 3
        for i, m in enumerate(states):
            assert m.stamp_ns == T0 + i * DT
            o_t_ee = field_value(m.msg, "O_T_EE")
            np.testing.assert_allclose(o_t_ee, pose(i).reshape(-1, order="F"))  # libfranka's column-major
            np.testing.assert_allclose(np.asarray(o_t_ee).reshape(4, 4, order="F"), pose(i))
            np.testing.assert_allclose(field_value(m.msg, "q"), np.arange(7) * 0.2 + i)
            np.testing.assert_allclose(field_value(m.msg, "tau_J"), np.full(7, 0.5))
            assert field_value(m.msg, "robot_mode") == 2
        if fmt == "mcap":
            assert not [n for n in rec.notes if "FrankaState" in n], rec.notes


def test_stamps_match_decoded_messages(sample: tuple[str, Path]) -> None:
    _, path = sample
    with open_recording(path) as rec:
        topics = list(rec.topics())
        assert [(s.topic, s.stamp_ns, s.log_ns) for s in rec.stamps(topics)] == [(m.topic, m.stamp_ns, m.log_ns) for m in rec.messages(topics)]
        assert all(s.stamp_ns is None for s in rec.stamps(topics, header=False))
        # scan's Stamps decode later, on demand, to the message messages() gives (ingest's single pass relies on it)
        later = [s.load() for s in rec.scan([], topics)]  # type: ignore[misc]
        now = list(rec.messages(topics))
        assert [(m.topic, m.msgtype, m.stamp_ns, m.log_ns, repr(m.msg)) for m in later] == \
            [(m.topic, m.msgtype, m.stamp_ns, m.log_ns, repr(m.msg)) for m in now]


def test_only_requested_topics_are_decoded(sample: tuple[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    fmt, path = sample
    calls: list[str] = []
    name = "deserialize_cdr" if fmt == "mcap" else "deserialize_ros1"
    real = getattr(Typestore, name)

    def spy(self: Typestore, rawdata: bytes, typename: str) -> object:
        calls.append(typename)
        return real(self, rawdata, typename)

    monkeypatch.setattr(Typestore, name, spy)
    with open_recording(path) as rec:
        assert len(list(rec.messages(["/gripper/command"]))) == 3
        assert "franka_msgs/msg/FrankaState" not in calls and "sensor_msgs/msg/Image" not in calls
        list(rec.messages(["/franka_state_controller/franka_states"]))
        assert calls.count("franka_msgs/msg/FrankaState") == 3
        calls.clear()
        assert len(list(rec.stamps(["/franka_state_controller/franka_states", "/camera/color/image_raw"]))) == 6
        assert calls == []  # header stamps are read without decoding


def test_unsupported_and_corrupt_images_are_refused(tmp_path: Path) -> None:
    for fmt in ("mcap", "bag"):
        m = Messages(fmt)
        ts = typestore_for(fmt)
        Image = ts.types["sensor_msgs/msg/Image"]

        def raw(encoding: str, data: np.ndarray, step: int, width: int = 4, height: int = 2, big: int = 0) -> object:
            return Image(header=m.header(T0, "cam"), height=height, width=width, encoding=encoding,
                         is_bigendian=big, step=step, data=data.astype(np.uint8).reshape(-1))

        path = tmp_path / f"odd{SUFFIX[fmt]}"
        padded = np.zeros((2, 4 * 3 + 5), np.uint8)
        padded[:, :12] = rgb(0, 2, 4).reshape(2, 12)
        rgba = np.dstack([rgb(1, 2, 4), np.full((2, 4), 7, np.uint8)])
        with write_recording(path, fmt) as w:
            w.write("/depth/image_raw", "sensor_msgs/msg/Image", raw("16UC1", np.zeros(16), 8), T0)
            w.write("/bayer", "sensor_msgs/msg/Image", raw("bayer_rggb8", np.zeros(8), 4), T0 + 1)
            w.write("/mono16", "sensor_msgs/msg/Image", raw("mono16", np.zeros(16), 8), T0 + 2)
            w.write("/padded", "sensor_msgs/msg/Image", raw("rgb8", padded, 17, big=1), T0 + 3)
            padded_bgr = padded.copy()
            padded_bgr[:, :12] = rgb(0, 2, 4)[:, :, ::-1].reshape(2, 12)
            w.write("/padded_bgr", "sensor_msgs/msg/Image", raw("bgr8", padded_bgr, 17), T0 + 3)
            w.write("/rgba", "sensor_msgs/msg/Image", raw("rgba8", rgba, 16), T0 + 4)
            w.write("/bgra", "sensor_msgs/msg/Image", raw("bgra8", rgba[:, :, [2, 1, 0, 3]], 16), T0 + 5)
            w.write("/short", "sensor_msgs/msg/Image", raw("rgb8", np.zeros(20), 12), T0 + 6)
            w.write("/garbage/compressed", "sensor_msgs/msg/CompressedImage", m.compressed_image(T0, "c", jpeg(rgb(0))[:40]), T0 + 7)
            w.write("/tiff/compressed", "sensor_msgs/msg/CompressedImage", m.compressed_image(T0, "c", b"II*\x00abcd", "tiff"), T0 + 8)
        with open_recording(path) as rec:
            msgs = {x.topic: x.msg for x in rec.messages(list(rec.topics()))}

        def where(topic: str) -> str:
            return f"{path}: {topic}"

        with pytest.raises(RecordingError, match=r"/depth/image_raw: image encoding '16UC1' is not supported"):
            decode_image(msgs["/depth/image_raw"], where("/depth/image_raw"))
        with pytest.raises(RecordingError, match=r"/bayer: image encoding 'bayer_rggb8' is not supported"):
            decode_image(msgs["/bayer"], where("/bayer"))
        with pytest.raises(RecordingError, match="'mono16' is not supported"):
            decode_image(msgs["/mono16"], where("/mono16"))
        np.testing.assert_array_equal(decode_image(msgs["/padded"]), rgb(0, 2, 4))  # row padding skipped
        np.testing.assert_array_equal(decode_image(msgs["/padded_bgr"]), rgb(0, 2, 4))
        np.testing.assert_array_equal(decode_image(msgs["/rgba"]), rgb(1, 2, 4))  # alpha dropped
        np.testing.assert_array_equal(decode_image(msgs["/bgra"]), rgb(1, 2, 4))
        with pytest.raises(RecordingError, match=r"/short: rgb8 image 4x2 .* got 20; the message is corrupt"):
            decode_image(msgs["/short"], where("/short"))
        with pytest.raises(RecordingError, match=r"/garbage/compressed: CompressedImage \(jpeg, 40 bytes\) cannot be decoded"):
            decode_image(msgs["/garbage/compressed"], where("/garbage/compressed"))
        with pytest.raises(RecordingError, match=r"/tiff/compressed: CompressedImage format 'tiff' is not supported"):
            decode_image(msgs["/tiff/compressed"], where("/tiff/compressed"))
        with pytest.raises(RecordingError, match="not a sensor_msgs/CompressedImage"):
            compressed_bytes(msgs["/padded"])


def test_decode_helpers_on_plain_objects() -> None:
    ros1 = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(secs=3, nsecs=4)))
    assert stamp_of(ros1) == 3_000_000_004
    assert stamp_of(SimpleNamespace(data=1.0)) is None
    img = SimpleNamespace(height=2, width=3, encoding="mono8", is_bigendian=0, step=3, data=bytes(range(6)))
    np.testing.assert_array_equal(decode_image(img), np.arange(6, dtype=np.uint8).reshape(2, 3))
    jpg = SimpleNamespace(format="rgb8; jpeg compressed bgr8", data=jpeg(rgb(2, 8, 8)))
    assert decode_image(jpg).shape == (8, 8, 3)
    grey = SimpleNamespace(format="mono8; png compressed ", data=cv2.imencode(".png", rgb(2)[:, :, 0])[1].tobytes())
    np.testing.assert_array_equal(decode_image(grey), rgb(2)[:, :, 0])


# --------------------------------------------------------------------------- definitions the file lacks


def _cdr_franka() -> bytes:
    m = Messages("mcap")
    msg = m.franka_state(T0, np.arange(7) * 0.1, np.zeros(7), pose(1))
    return bytes(typestore_for("mcap").serialize_cdr(msg, "franka_msgs/msg/FrankaState", little_endian=True))


def write_mcap_with_empty_schema(path: Path) -> Path:
    ts = typestore_for("mcap")
    with path.open("wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2", library="test")
        empty = w.register_schema("franka_msgs/msg/FrankaState", SchemaEncoding.ROS2, b"")
        text, _ = ts.generate_msgdef("std_msgs/msg/Float64", ros_version=2)
        good = w.register_schema("std_msgs/msg/Float64", SchemaEncoding.ROS2, text.encode())
        franka = w.register_channel("/franka_states", MessageEncoding.CDR, empty)
        nothing = w.register_channel("/no_schema", MessageEncoding.CDR, 0)
        value = w.register_channel("/value", MessageEncoding.CDR, good)
        data = bytes(ts.serialize_cdr(Messages("mcap").float64(1.5), "std_msgs/msg/Float64", little_endian=True))
        for i in range(3):
            w.add_message(franka, log_time=T0 + i, data=_cdr_franka(), publish_time=T0 + i)
            w.add_message(nothing, log_time=T0 + i, data=data, publish_time=T0 + i)
            w.add_message(value, log_time=T0 + i, data=data, publish_time=T0 + i)
        w.finish()
    return path


def test_mcap_empty_schema_is_refused_unless_msg_paths_have_it(tmp_path: Path) -> None:
    path = write_mcap_with_empty_schema(tmp_path / "empty_schema.mcap")
    with open_recording(path) as rec:
        assert rec.topics()["/franka_states"].count == 3
        assert [m.msg.data for m in rec.messages(["/value"])] == [1.5] * 3  # other topics are unaffected
        with pytest.raises(RecordingError, match=r"/franka_states has an empty schema for franka_msgs/msg/FrankaState.*msg_paths"):
            rec.messages(["/franka_states"])
        with pytest.raises(RecordingError, match=r"/no_schema has no schema.*msg_paths"):
            rec.messages(["/no_schema"])
    folder = tmp_path / "msgs"
    shutil.copytree(msg_dir() / "franka_msgs", folder / "franka_msgs")
    with open_recording(path, [folder]) as rec:
        states = list(rec.messages(["/franka_states"]))
        assert len(states) == 3 and states[0].stamp_ns == T0
        np.testing.assert_allclose(field_value(states[0].msg, "O_T_EE"), pose(1).reshape(-1, order="F"))
    with pytest.raises(RecordingError, match="msg_paths folder .* not found"):
        with open_recording(path, [tmp_path / "nowhere"]) as rec:
            rec.messages(["/franka_states"])


def test_rosbag2_folders_written_by_rosbags(tmp_path: Path) -> None:
    """rosbag2 sqlite3 and mcap folders (with definitions), and a folder split into two mcap files."""
    ts = typestore_for("mcap")
    m = Messages("mcap")
    folders = {}
    for plugin, name in ((StoragePlugin.SQLITE3, "sq"), (StoragePlugin.MCAP, "mc"), (StoragePlugin.MCAP, "mc2")):
        folder = tmp_path / name
        offset = 10 * DT if name == "mc2" else 0
        with Rosbag2Writer(folder, version=9, storage_plugin=plugin) as w:
            js = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
            fs = w.add_connection("/franka", "franka_msgs/msg/FrankaState", typestore=ts)
            for i in range(4):
                t = T0 + offset + i * DT
                w.write(js, t + 7, ts.serialize_cdr(m.joint_state(t, JOINTS, np.full(7, float(i))), js.msgtype))
                w.write(fs, t + 9, ts.serialize_cdr(m.franka_state(t, np.full(7, float(i)), np.zeros(7), pose(i)), fs.msgtype))
        folders[name] = folder
    for name, cls in (("sq", RosbagsRecording), ("mc", McapRecording)):
        with open_recording(folders[name]) as rec:
            assert isinstance(rec, cls)
            assert {t: (i.msgtype, i.count) for t, i in rec.topics().items()} == {
                "/joint_states": ("sensor_msgs/msg/JointState", 4),
                "/franka": ("franka_msgs/msg/FrankaState", 4),
            }
            states = list(rec.messages(["/franka"]))
            np.testing.assert_allclose(field_value(states[3].msg, "O_T_EE"), pose(3).reshape(-1, order="F"))
            assert [s.stamp_ns for s in states] == [T0 + i * DT for i in range(4)]
        with open_recording(folders[name] / "metadata.yaml") as rec:  # the metadata file names its folder
            assert rec.path == folders[name]
    # a split recording: one folder, two mcap files listed in metadata.yaml
    split = tmp_path / "split"
    split.mkdir()
    files = []
    for name in ("mc", "mc2"):
        src = next(folders[name].glob("*.mcap"))
        shutil.copy(src, split / f"{name}_0.mcap")
        files.append(f"{name}_0.mcap")
    meta = yaml.safe_load((folders["mc"] / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = files
    (split / "metadata.yaml").write_text(yaml.safe_dump(meta))
    with open_recording(split) as rec:
        assert isinstance(rec, MergedRecording)
        assert rec.topics()["/franka"].count == 8
        logs = [x.log_ns for x in rec.messages(["/franka", "/joint_states"])]
        assert logs == sorted(logs) and len(logs) == 16
        assert rec.start_ns == T0 + 7 and rec.end_ns == T0 + 13 * DT + 9


# --------------------------------------------------------------------------- what is not a recording


def test_truncated_and_garbage_files_name_the_file(tmp_path: Path) -> None:
    good = write_sample(tmp_path / "good.mcap", "mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 4])  # inside its one chunk
    with open_recording(cut) as rec:  # a crashed recorder's file: read up to the cut, with a warning
        assert rec.damage is not None and "cut.mcap: no summary or footer" in rec.damage
    with pytest.raises(RecordingError, match=r"cut\.mcap: no summary or footer.*--strict"):
        open_recording(cut, strict=True)
    bag = write_sample(tmp_path / "good.bag", "bag")
    cut_bag = tmp_path / "cut.bag"
    cut_bag.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    with open_recording(cut_bag) as rec:  # no index: read record by record
        assert rec.damage is not None and "cut.bag: no index" in rec.damage and "reindex" in rec.damage
    with pytest.raises(RecordingError, match=r"cut\.bag: no index.*--strict"):
        open_recording(cut_bag, strict=True)
    rng = np.random.default_rng(0)
    for name in ("noise.mcap", "noise.bag", "noise.db3", "noise.xyz"):
        (tmp_path / name).write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
        with pytest.raises(RecordingError, match=rf"{name}: not .*expected an MCAP file"):
            open_recording(tmp_path / name)
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(RecordingError, match=r"empty\.mcap: not an MCAP file: it is empty"):
        open_recording(tmp_path / "empty.mcap")
    with pytest.raises(RecordingError, match=r"missing\.mcap: recording not found"):
        open_recording(tmp_path / "missing.mcap")
    folder = tmp_path / "folder"
    folder.mkdir()
    shutil.copy(good, folder / "x.mcap")
    with pytest.raises(RecordingError, match=r"folder: a folder without metadata\.yaml .*x\.mcap"):
        open_recording(folder)
    (folder / "metadata.yaml").write_text("just: text\n")
    with pytest.raises(RecordingError, match=r"metadata\.yaml: not rosbag2 metadata"):
        open_recording(folder)


def test_files_are_read_by_what_they_are_not_their_names(tmp_path: Path) -> None:
    mcap = write_sample(tmp_path / "x.mcap", "mcap", frames=1)
    shutil.copy(mcap, tmp_path / "really_mcap.bag")
    with open_recording(tmp_path / "really_mcap.bag") as rec:
        assert rec.kind == "MCAP" and rec.topics()["/joint_states"].count == 1
    bag = write_sample(tmp_path / "x.bag", "bag", frames=1)
    shutil.copy(bag, tmp_path / "really_bag.mcap")
    with pytest.raises(RecordingError, match=r"really_bag\.mcap: a ROS 1 bag, but named \.mcap; rename it to \*\.bag"):
        open_recording(tmp_path / "really_bag.mcap")


@pytest.mark.parametrize(
    "layout",
    [
        {"chunk_size": 256},  # many chunks, overlapping in time
        {"use_chunking": False},  # messages outside chunks
        {"chunk_size": 256, "index_types": IndexType.NONE, "use_statistics": False, "repeat_channels": False, "repeat_schemas": False},
    ],
    ids=["small-chunks", "unchunked", "no-index"],
)
def test_mcap_layouts_and_log_time_order(tmp_path: Path, layout: dict) -> None:
    """Messages come in log-time order even when the file holds them out of order; listing needs no decoding."""
    ts = typestore_for("mcap")
    m = Messages("mcap")
    path = tmp_path / "layout.mcap"
    text, _ = ts.generate_msgdef("sensor_msgs/msg/JointState", ros_version=2)
    ftext, _ = ts.generate_msgdef("std_msgs/msg/Float64", ros_version=2)
    with path.open("wb") as f:
        w = McapWriter(f, **layout)
        w.start(profile="ros2", library="test")
        js = w.register_channel("/js", MessageEncoding.CDR, w.register_schema("sensor_msgs/msg/JointState", SchemaEncoding.ROS2, text.encode()))
        fl = w.register_channel("/f", MessageEncoding.CDR, w.register_schema("std_msgs/msg/Float64", SchemaEncoding.ROS2, ftext.encode()))
        for i in range(20):  # all of /js first, then all of /f: the file is not in log-time order
            data = ts.serialize_cdr(m.joint_state(T0 + i * DT, JOINTS, np.full(7, float(i))), "sensor_msgs/msg/JointState", little_endian=True)
            w.add_message(js, log_time=T0 + i * DT + 5, data=bytes(data), publish_time=T0 + i * DT + 5)
        for i in range(20):
            data = ts.serialize_cdr(m.float64(i), "std_msgs/msg/Float64", little_endian=True)
            w.add_message(fl, log_time=T0 + i * DT + 6, data=bytes(data), publish_time=T0 + i * DT + 6)
        w.finish()
    with open_recording(path) as rec:
        assert rec.topics() == {
            "/f": TopicInfo("/f", "std_msgs/msg/Float64", 20, T0 + 6, T0 + 19 * DT + 6),
            "/js": TopicInfo("/js", "sensor_msgs/msg/JointState", 20, T0 + 5, T0 + 19 * DT + 5),
        }
        assert (rec.start_ns, rec.end_ns) == (T0 + 5, T0 + 19 * DT + 6)
        got = [(x.topic, x.log_ns) for x in rec.messages(["/js", "/f"])]
        assert got == [(t, T0 + i * DT + (5 if t == "/js" else 6)) for i in range(20) for t in ("/js", "/f")]
        assert [x.msg.data for x in rec.messages(["/f"])] == [float(i) for i in range(20)]
        assert [s.stamp_ns for s in rec.stamps(["/js"])] == [T0 + i * DT for i in range(20)]


def test_a_span_table_gives_back_its_spans_and_picks_those_that_may_hold_a_channel() -> None:
    spans = [Span(100, 200, 50, 60, True, frozenset({1})), Span(8, 100, 10, 70, True, frozenset({1, 2})),
             Span(200, 230, 50, 55, False, None), Span(230, 300, 5, 2**64 - 1, True, frozenset({3})),
             Span(300, 400, 80, 90, True, frozenset({1}))]
    table = SpanTable(spans)
    assert len(table) == 5 and list(table) == spans and table[-1] == spans[-1] and table[1:3] == spans[1:3]
    assert table[4].channels is table[0].channels  # one set object for spans with the same channels
    # By (first log time, offset); a span whose channels are not known may hold anything.
    assert table.may_hold({1}) == [1, 0, 2, 4]
    assert table.may_hold({2}) == [1, 2]
    assert table.may_hold({3}) == [3, 2]
    assert table.may_hold({9}) == [2]
    assert table.verified == bytearray(5)


GRIP_MSG = "std_msgs/Header header\nfloat64 Width_MM\nuint8 OPEN=0\n"


def write_db3_without_definitions(folder: Path, encoding: str = "ros2msg") -> Path:
    """A rosbag2 sqlite3 folder whose stored definitions were blanked, as bags recorded without them are."""
    import apsw

    ts = typestore_for("mcap")
    custom = Typestore()
    custom.fielddefs.update(ts.fielddefs)
    custom.types.update(ts.types)
    custom.register(get_types_from_msg(GRIP_MSG, "my_msgs/msg/Grip"))
    m = Messages("mcap")
    with Rosbag2Writer(folder, version=9) as w:
        grip = w.add_connection("/grip", "my_msgs/msg/Grip", typestore=custom)
        fs = w.add_connection("/franka", "franka_msgs/msg/FrankaState", typestore=ts)
        for i in range(2):
            msg = custom.types["my_msgs/msg/Grip"](header=m.header(T0 + i, "g"), Width_MM=12.5 + i)
            w.write(grip, T0 + i, custom.serialize_cdr(msg, "my_msgs/msg/Grip"))
            w.write(fs, T0 + i, ts.serialize_cdr(m.franka_state(T0 + i, np.full(7, 0.1), np.zeros(7), pose(i)), fs.msgtype))
    con = apsw.Connection(str(next(folder.glob("*.db3"))))
    con.execute("UPDATE message_definitions SET encoding=?, encoded_message_definition='', type_description_hash=''", (encoding,))
    con.execute("UPDATE topics SET type_description_hash=''")
    con.close()
    return folder


def test_rosbag2_without_definitions_uses_msg_paths_and_shipped_types(tmp_path: Path) -> None:
    folder = write_db3_without_definitions(tmp_path / "nodefs")
    with open_recording(folder) as rec:
        states = list(rec.messages(["/franka"]))  # the shipped franka_msgs/FrankaState
        np.testing.assert_allclose(field_value(states[1].msg, "O_T_EE"), pose(1).reshape(-1, order="F"))
        with pytest.raises(RecordingError, match=r"topic /grip: the recording carries no definition of my_msgs/msg/Grip.*my_msgs/msg/Grip\.msg.*msg_paths"):
            rec.messages(["/grip"])
    msgs = tmp_path / "msgs" / "my_msgs" / "msg"
    msgs.mkdir(parents=True)
    (msgs / "Grip.msg").write_text(GRIP_MSG)
    with open_recording(folder, [tmp_path / "msgs"]) as rec:
        grips = list(rec.messages(["/grip"]))
        assert [field_value(g.msg, "Width_MM") for g in grips] == [12.5, 13.5]
        assert [g.stamp_ns for g in grips] == [T0, T0 + 1]
        assert [s.stamp_ns for s in rec.stamps(["/grip"])] == [T0, T0 + 1]
    unknown = write_db3_without_definitions(tmp_path / "unknown", encoding="unknown")
    with pytest.raises(RecordingError, match=r"unknown: the rosbag2 \(sqlite3\) stores message definitions with encoding 'unknown'"):
        open_recording(unknown)

"""Write synthetic recordings the way the real ROS tools write them.

* ``mcap``: one ROS 2 Humble MCAP file laid out like ``ros2 bag record -s mcap``
  (profile ``ros2``, ``ros2msg`` schemas with the concatenated ``.msg`` text, ``cdr``
  messages, ``offered_qos_profiles`` channel metadata, zstd chunks, summary and indexes).
* ``bag``: a ROS 1 Noetic bag v2.0 like ``rosbag record`` (connections with md5sum,
  message_definition, callerid and latching).

``Messages`` builds typed message objects for one format's typestore. Files are written
under a temporary name and renamed on close, and the same calls give the same bytes.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Mapping, Sequence
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import IO, Literal, Protocol, Self

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.msg import normalize_msgtype
from rosbags.typesys.store import Typestore

from tapvla_convert import __version__
from tapvla_convert.errors import RecordingError
from tapvla_convert.msgs import register_custom_types

Format = Literal["mcap", "bag"]
Encoding = Literal["rgb8", "bgr8", "mono8"]
#: (stamp_ns, parent_frame, child_frame, translation xyz, quaternion xyzw)
TransformSpec = tuple[int, str, str, Sequence[float], Sequence[float]]

#: Topic that carries the ``metadata`` dict as JSON in every format (a ROS 1 bag has no other place).
METADATA_TOPIC = "/tapvla/metadata"
#: Name of the MCAP metadata record that also carries it.
METADATA_RECORD = "tapvla"
#: Topics a real recorder sees from latched / transient-local publishers.
LATCHED_TOPICS = frozenset({"/tf_static", METADATA_TOPIC})

_FORMATS: tuple[Format, ...] = ("mcap", "bag")
_STORES: dict[Format, Stores] = {"mcap": Stores.ROS2_HUMBLE, "bag": Stores.ROS1_NOETIC}
# ros2 bag record's mcap plugin uses libmcap's default chunk size (768 KiB).
_MCAP_CHUNK_SIZE = 768 * 1024
_MCAP_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_BAG_COMPRESSION = {"lz4": Bag1Writer.CompressionFormat.LZ4, "bz2": Bag1Writer.CompressionFormat.BZ2}
_MCAP_LIBRARY = f"tapvla-convert {__version__} synth (rosbag2 humble layout); {LIBRARY_IDENTIFIER}"
_BAG_CALLERID = "/tapvla_synth"

# rmw enum values as rosbag2 Humble writes them (integers, not names).
_RELIABLE, _TRANSIENT_LOCAL, _VOLATILE = 1, 1, 2
_HISTORY_UNKNOWN, _LIVELINESS_AUTOMATIC = 3, 1
# RMW_DURATION_INFINITE (INT64_MAX ns) split into sec/nsec, as Humble prints it.
_INFINITE_SEC, _INFINITE_NSEC = 9223372036, 854775807


# --------------------------------------------------------------------------- typestores


@cache
def typestore_for(fmt: Format) -> Typestore:
    """The rosbags typestore of one format (Humble or Noetic) with the project's custom types."""
    _check_format(fmt)
    return register_custom_types(get_typestore(_STORES[fmt]))


def _check_format(fmt: str) -> None:
    if fmt not in _FORMATS:
        raise RecordingError(f"unknown recording format {fmt!r}; use one of {', '.join(_FORMATS)}")


def msgtype_of(msg: object) -> str:
    """The normalised type name (``sensor_msgs/msg/Image``) of a rosbags message object."""
    name = getattr(msg, "__msgtype__", None)
    if not isinstance(name, str):
        raise RecordingError(f"{type(msg).__name__} is not a rosbags message object (no __msgtype__)")
    return name


def qos_profiles_yaml(topic: str) -> str:
    """``offered_qos_profiles`` text as rosbag2 Humble stores it for one publisher of ``topic``.

    Durability is transient_local for latched topics (``/tf_static``), else volatile.
    """
    durability = _TRANSIENT_LOCAL if topic in LATCHED_TOPICS else _VOLATILE
    infinite = f"    sec: {_INFINITE_SEC}\n    nsec: {_INFINITE_NSEC}"
    # yaml-cpp's block style, no trailing newline, like rosbag2's serializer.
    return (
        f"- history: {_HISTORY_UNKNOWN}\n"
        "  depth: 0\n"
        f"  reliability: {_RELIABLE}\n"
        f"  durability: {durability}\n"
        f"  deadline:\n{infinite}\n"
        f"  lifespan:\n{infinite}\n"
        f"  liveliness: {_LIVELINESS_AUTOMATIC}\n"
        f"  liveliness_lease_duration:\n{infinite}\n"
        "  avoid_ros_namespace_conventions: false"
    )


# --------------------------------------------------------------------------- writers


class RecordingWriter(Protocol):
    """An open recording: ``write`` in non-decreasing log time, then ``close`` (or use ``with``)."""

    path: Path

    def write(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None: ...

    def close(self) -> None: ...

    def abort(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None: ...


def open_recording(
    path: Path,
    fmt: Format,
    metadata: Mapping[str, str] | None = None,
    *,
    compression: str | None = None,
) -> RecordingWriter:
    """Start a recording at ``path`` (replaced atomically on close).

    ``metadata`` goes to the ``/tapvla/metadata`` topic (std_msgs/String, JSON) and, for
    MCAP, also to the ``tapvla`` metadata record. ``compression``: MCAP ``zstd`` (default),
    ``lz4`` or ``none``; bag ``none`` (default), ``lz4`` or ``bz2``.
    """
    _check_format(fmt)
    meta = _check_metadata(metadata)
    path = Path(path)
    if not path.parent.is_dir():
        raise RecordingError(f"cannot write recording {path}: folder {path.parent} does not exist")
    if fmt == "mcap":
        return _McapRecording(path, meta, compression or "zstd")
    return _BagRecording(path, meta, compression or "none")


def _check_metadata(metadata: Mapping[str, str] | None) -> dict[str, str] | None:
    if metadata is None:
        return None
    bad = [k for k, v in metadata.items() if not isinstance(k, str) or not isinstance(v, str)]
    if bad:
        raise RecordingError(f"recording metadata must map str to str; bad entries: {bad!r}")
    return dict(metadata)


def _temp_path(path: Path) -> Path:
    # Same folder so the rename is atomic; random part so concurrent writers never collide.
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.partial")


class _Recording:
    """Shared part: ordering checks, topic bookkeeping, metadata topic, atomic rename."""

    def __init__(self, path: Path, fmt: Format, metadata: dict[str, str] | None) -> None:
        self.path = path
        self.fmt: Format = fmt
        self.typestore = typestore_for(fmt)
        self._tmp = _temp_path(path)
        self._metadata = metadata
        self._metadata_pending = metadata is not None
        self._topic_types: dict[str, str] = {}
        self._last_log_ns = 0
        self._open = True

    # -- format specific hooks
    def _add_topic(self, topic: str, msgtype: str) -> None:
        raise NotImplementedError

    def _write_raw(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError

    def _discard(self) -> None:
        raise NotImplementedError

    # -- public API
    def write(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None:
        """Append one message; ``log_ns`` (receive time) must not go back in time."""
        if not self._open:
            raise RecordingError(f"recording {self.path} is already closed; cannot write {topic}")
        name = normalize_msgtype(msgtype)
        if msgtype_of(msg) != name:
            raise RecordingError(f"{topic}: message is a {msgtype_of(msg)}, but the type given is {msgtype}")
        if log_ns < 0:
            raise RecordingError(f"{topic}: log time {log_ns} ns is negative")
        if log_ns < self._last_log_ns:
            raise RecordingError(
                f"{topic}: log time {log_ns} ns is before the previous message ({self._last_log_ns} ns); "
                "write messages in non-decreasing log time"
            )
        if self._metadata_pending:
            # Logged with the first message, so it does not stretch the recording's time span.
            self._metadata_pending = False
            self.write(METADATA_TOPIC, "std_msgs/msg/String", self._metadata_msg(), log_ns)
        self._last_log_ns = log_ns
        known = self._topic_types.get(topic)
        if known is None:
            self._add_topic(topic, name)
            self._topic_types[topic] = name
        elif known != name:
            raise RecordingError(f"{topic}: already recorded as {known}, cannot also write {name}")
        try:
            self._write_raw(topic, name, msg, log_ns)
        except RecordingError:
            raise
        except Exception as exc:  # rosbags serialisers raise assorted errors on bad field values
            raise RecordingError(f"{topic}: cannot serialise {name} for {self.fmt}: {exc}") from exc

    def close(self) -> None:
        """Finish the file and move it to ``path``. Closing twice is harmless."""
        if not self._open:
            return
        if self._metadata_pending:
            self.write(METADATA_TOPIC, "std_msgs/msg/String", self._metadata_msg(), 0)
        self._open = False
        try:
            self._finish()
            os.replace(self._tmp, self.path)
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise

    def abort(self) -> None:
        """Drop the half-written file; ``path`` is left as it was."""
        if not self._open:
            return
        self._open = False
        try:
            self._discard()
        finally:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _metadata_msg(self) -> object:
        text = json.dumps(self._metadata, sort_keys=True, ensure_ascii=False)
        return self.typestore.types["std_msgs/msg/String"](data=text)


class _McapRecording(_Recording):
    """ROS 2 MCAP, laid out as rosbag2_storage_mcap writes it."""

    def __init__(self, path: Path, metadata: dict[str, str] | None, compression: str) -> None:
        if compression not in _MCAP_COMPRESSION:
            raise RecordingError(f"MCAP compression {compression!r} unknown; use one of {', '.join(_MCAP_COMPRESSION)}")
        super().__init__(path, "mcap", metadata)
        self._stream: IO[bytes] = self._tmp.open("xb")
        self._writer = McapWriter(
            self._stream, chunk_size=_MCAP_CHUNK_SIZE, compression=_MCAP_COMPRESSION[compression]
        )
        self._writer.start(profile="ros2", library=_MCAP_LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        if metadata is not None:
            self._writer.add_metadata(METADATA_RECORD, metadata)

    def _add_topic(self, topic: str, msgtype: str) -> None:
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            text, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            schema_id = self._writer.register_schema(msgtype, SchemaEncoding.ROS2, text.encode())
            self._schemas[msgtype] = schema_id
        self._channels[topic] = self._writer.register_channel(
            topic, MessageEncoding.CDR, schema_id, {"offered_qos_profiles": qos_profiles_yaml(topic)}
        )

    def _write_raw(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None:
        # Little endian pinned: the default follows the host, which would break determinism.
        data = bytes(self.typestore.serialize_cdr(msg, msgtype, little_endian=True))
        # rosbag2 stores the receive time as both log and publish time, sequence 0.
        self._writer.add_message(self._channels[topic], log_time=log_ns, data=data, publish_time=log_ns)

    def _finish(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._stream.close()

    def _discard(self) -> None:
        self._stream.close()


class _BagRecording(_Recording):
    """ROS 1 bag v2.0 through rosbags' writer (it stores no wall-clock time)."""

    def __init__(self, path: Path, metadata: dict[str, str] | None, compression: str) -> None:
        if compression != "none" and compression not in _BAG_COMPRESSION:
            raise RecordingError(f"bag compression {compression!r} unknown; use none, lz4 or bz2")
        super().__init__(path, "bag", metadata)
        self._writer = Bag1Writer(self._tmp)
        if compression != "none":
            self._writer.set_compression(_BAG_COMPRESSION[compression])
        self._writer.open()
        self._connections: dict[str, Connection] = {}
        self._seq: dict[str, int] = {}  # ROS 1 header seq per topic

    def _add_topic(self, topic: str, msgtype: str) -> None:
        # Given the typestore name, rosbags writes the ROS 1 name, md5sum and full definition.
        self._connections[topic] = self._writer.add_connection(
            topic,
            msgtype,
            typestore=self.typestore,
            callerid=_BAG_CALLERID,
            latching=1 if topic in LATCHED_TOPICS else 0,
        )

    def _write_raw(self, topic: str, msgtype: str, msg: object, log_ns: int) -> None:
        header = getattr(msg, "header", None)
        if header is not None and hasattr(header, "seq"):
            # A ROS 1 publisher numbers its messages: seq counts up per topic from 0.
            header.seq = self._seq.get(topic, 0)
            self._seq[topic] = header.seq + 1
        self._writer.write(self._connections[topic], log_ns, self.typestore.serialize_ros1(msg, msgtype))

    def _finish(self) -> None:
        self._writer.close()

    def _discard(self) -> None:
        self._writer.abort()


# --------------------------------------------------------------------------- messages


def _vector(name: str, values: Sequence[float] | np.ndarray, size: int | None = None) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if size is not None and arr.size != size:
        raise RecordingError(f"{name} needs {size} values, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise RecordingError(f"{name} has non-finite values")
    return np.ascontiguousarray(arr)


def _column_major(name: str, matrix: Sequence[float] | np.ndarray | None) -> np.ndarray:
    """A 4x4 pose as libfranka's 16 column-major values; a flat 16-vector is taken as already so."""
    if matrix is None:
        return np.eye(4).reshape(-1, order="F")
    arr = np.asarray(matrix, dtype=np.float64)
    if arr.shape == (4, 4):
        return _vector(name, arr.reshape(-1, order="F"), 16)
    if arr.shape == (16,):
        return _vector(name, arr, 16)
    raise RecordingError(f"{name} must be a 4x4 matrix (or 16 column-major values), got shape {arr.shape}")


class Messages:
    """Builds message objects for one format's typestore (ROS 2 Humble for mcap, ROS 1 Noetic for bag)."""

    _CHANNELS: dict[str, int] = {"rgb8": 3, "bgr8": 3, "mono8": 1}

    def __init__(self, fmt: Format) -> None:
        self.fmt: Format = fmt
        self.typestore = typestore_for(fmt)

    def _new(self, msgtype: str, **fields: object) -> object:
        return self.typestore.types[msgtype](**fields)

    def time(self, stamp_ns: int) -> object:
        """builtin_interfaces/Time (also what rosbags uses for ROS 1 ``time``)."""
        if stamp_ns < 0:
            raise RecordingError(f"time stamp {stamp_ns} ns is negative")
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return self._new("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)

    def header(self, stamp_ns: int, frame_id: str) -> object:
        """std_msgs/Header; for ROS 1 the bag writer sets ``seq`` (per topic, as a publisher does)."""
        if self.fmt == "mcap":
            return self._new("std_msgs/msg/Header", stamp=self.time(stamp_ns), frame_id=frame_id)
        return self._new("std_msgs/msg/Header", seq=0, stamp=self.time(stamp_ns), frame_id=frame_id)

    def image(self, stamp_ns: int, frame_id: str, array: np.ndarray, encoding: Encoding) -> object:
        """sensor_msgs/Image from an HxWx3 (rgb8/bgr8) or HxW (mono8) uint8 array."""
        channels = self._CHANNELS.get(encoding)
        if channels is None:
            raise RecordingError(f"image encoding {encoding!r} unsupported; use rgb8, bgr8 or mono8")
        arr = np.asarray(array)
        if channels == 1 and arr.ndim == 3 and arr.shape[2] == 1:
            arr = arr[:, :, 0]
        expected_ndim = 2 if channels == 1 else 3
        if arr.dtype != np.uint8 or arr.ndim != expected_ndim or (channels == 3 and arr.shape[2] != 3):
            raise RecordingError(
                f"{encoding} image needs a uint8 array of shape {'HxW' if channels == 1 else 'HxWx3'}, "
                f"got {arr.dtype} {arr.shape}"
            )
        height, width = arr.shape[:2]
        return self._new(
            "sensor_msgs/msg/Image",
            header=self.header(stamp_ns, frame_id),
            height=height,
            width=width,
            encoding=encoding,
            is_bigendian=0,
            step=width * channels,
            data=np.ascontiguousarray(arr).reshape(-1),
        )

    def compressed_image(self, stamp_ns: int, frame_id: str, data: bytes, fmt: str = "jpeg") -> object:
        """sensor_msgs/CompressedImage with already-encoded bytes (e.g. from cv2.imencode)."""
        return self._new(
            "sensor_msgs/msg/CompressedImage",
            header=self.header(stamp_ns, frame_id),
            format=fmt,
            data=np.frombuffer(bytes(data), dtype=np.uint8).copy(),
        )

    def joint_state(
        self,
        stamp_ns: int,
        names: Sequence[str],
        position: Sequence[float] | np.ndarray,
        velocity: Sequence[float] | np.ndarray | None = None,
        effort: Sequence[float] | np.ndarray | None = None,
        frame_id: str = "",
    ) -> object:
        """sensor_msgs/JointState; missing velocity/effort are empty arrays, as publishers send them."""
        n = len(names)
        return self._new(
            "sensor_msgs/msg/JointState",
            header=self.header(stamp_ns, frame_id),
            name=list(names),
            position=_vector("position", position, n),
            velocity=_vector("velocity", velocity, n) if velocity is not None else np.zeros(0),
            effort=_vector("effort", effort, n) if effort is not None else np.zeros(0),
        )

    def camera_info(
        self,
        stamp_ns: int,
        frame_id: str,
        width: int,
        height: int,
        K: Sequence[Sequence[float]] | np.ndarray,
        D: Sequence[float] | np.ndarray,
        distortion_model: str = "plumb_bob",
        R: Sequence[Sequence[float]] | np.ndarray | None = None,
        P: Sequence[Sequence[float]] | np.ndarray | None = None,
    ) -> object:
        """sensor_msgs/CameraInfo; R defaults to identity and P to [K | 0] (a monocular camera)."""
        k = _vector("K", K, 9)
        r = _vector("R", np.eye(3) if R is None else R, 9)
        p = _vector("P", np.hstack([k.reshape(3, 3), np.zeros((3, 1))]) if P is None else P, 12)
        # ROS 1 spells the matrices D/K/R/P, ROS 2 d/k/r/p.
        names = ("D", "K", "R", "P") if self.fmt == "bag" else ("d", "k", "r", "p")
        roi = self._new(
            "sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return self._new(
            "sensor_msgs/msg/CameraInfo",
            header=self.header(stamp_ns, frame_id),
            height=int(height),
            width=int(width),
            distortion_model=distortion_model,
            **dict(zip(names, (_vector("D", D), k, r, p), strict=True)),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def transform_stamped(
        self,
        stamp_ns: int,
        parent: str,
        child: str,
        translation: Sequence[float],
        quaternion_xyzw: Sequence[float],
    ) -> object:
        """geometry_msgs/TransformStamped of ``child`` in ``parent``."""
        t = _vector("translation", translation, 3)
        q = _vector("quaternion", quaternion_xyzw, 4)
        transform = self._new(
            "geometry_msgs/msg/Transform",
            translation=self._new("geometry_msgs/msg/Vector3", x=t[0], y=t[1], z=t[2]),
            rotation=self._new("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        return self._new(
            "geometry_msgs/msg/TransformStamped",
            header=self.header(stamp_ns, parent),
            child_frame_id=child,
            transform=transform,
        )

    def tf_message(self, transforms: Sequence[TransformSpec]) -> object:
        """tf2_msgs/TFMessage from ``(stamp_ns, parent, child, translation, quaternion_xyzw)`` tuples."""
        return self._new(
            "tf2_msgs/msg/TFMessage", transforms=[self.transform_stamped(*spec) for spec in transforms]
        )

    def float64(self, value: float) -> object:
        """std_msgs/Float64."""
        return self._new("std_msgs/msg/Float64", data=float(value))

    def string(self, text: str) -> object:
        """std_msgs/String."""
        return self._new("std_msgs/msg/String", data=text)

    def franka_state(
        self,
        stamp_ns: int,
        q: Sequence[float] | np.ndarray,
        dq: Sequence[float] | np.ndarray,
        O_T_EE: Sequence[float] | np.ndarray,  # noqa: N803 - franka_ros's field names
        *,
        frame_id: str = "",
        q_d: Sequence[float] | np.ndarray | None = None,
        dq_d: Sequence[float] | np.ndarray | None = None,
        tau_J: Sequence[float] | np.ndarray | None = None,  # noqa: N803
        dtau_J: Sequence[float] | np.ndarray | None = None,  # noqa: N803
        tau_J_d: Sequence[float] | np.ndarray | None = None,  # noqa: N803
        tau_ext_hat_filtered: Sequence[float] | np.ndarray | None = None,
        O_F_ext_hat_K: Sequence[float] | np.ndarray | None = None,  # noqa: N803
        K_F_ext_hat_K: Sequence[float] | np.ndarray | None = None,  # noqa: N803
        O_T_EE_d: Sequence[float] | np.ndarray | None = None,  # noqa: N803
        F_T_EE: Sequence[float] | np.ndarray | None = None,  # noqa: N803
        EE_T_K: Sequence[float] | np.ndarray | None = None,  # noqa: N803
        cartesian_collision: Sequence[float] | np.ndarray | None = None,
        cartesian_contact: Sequence[float] | np.ndarray | None = None,
        m_ee: float = 0.0,
        m_load: float = 0.0,
        time_s: float | None = None,
        robot_mode: int = 2,
    ) -> object:
        """franka_msgs/FrankaState (project subset). Poses are 4x4, stored column-major as libfranka does.

        Desired values default to the measured ones, F_T_EE/EE_T_K to identity, torques and
        wrenches to zero, ``time`` to the stamp in seconds, ``robot_mode`` to MOVE (2).
        """

        def vec(name: str, value: Sequence[float] | np.ndarray | None, size: int, default: np.ndarray) -> np.ndarray:
            return default if value is None else _vector(name, value, size)

        q_arr, dq_arr = _vector("q", q, 7), _vector("dq", dq, 7)
        zeros7, zeros6 = np.zeros(7), np.zeros(6)
        pose = _column_major("O_T_EE", O_T_EE)
        return self._new(
            "franka_msgs/msg/FrankaState",
            header=self.header(stamp_ns, frame_id),
            cartesian_collision=vec("cartesian_collision", cartesian_collision, 6, zeros6),
            cartesian_contact=vec("cartesian_contact", cartesian_contact, 6, zeros6),
            q=q_arr,
            q_d=vec("q_d", q_d, 7, q_arr),
            dq=dq_arr,
            dq_d=vec("dq_d", dq_d, 7, dq_arr),
            tau_J=vec("tau_J", tau_J, 7, zeros7),
            dtau_J=vec("dtau_J", dtau_J, 7, zeros7),
            tau_J_d=vec("tau_J_d", tau_J_d, 7, zeros7),
            K_F_ext_hat_K=vec("K_F_ext_hat_K", K_F_ext_hat_K, 6, zeros6),
            O_F_ext_hat_K=vec("O_F_ext_hat_K", O_F_ext_hat_K, 6, zeros6),
            tau_ext_hat_filtered=vec("tau_ext_hat_filtered", tau_ext_hat_filtered, 7, zeros7),
            m_ee=float(m_ee),
            m_load=float(m_load),
            O_T_EE=pose,
            O_T_EE_d=pose if O_T_EE_d is None else _column_major("O_T_EE_d", O_T_EE_d),
            F_T_EE=_column_major("F_T_EE", F_T_EE),
            EE_T_K=_column_major("EE_T_K", EE_T_K),
            time=float(stamp_ns) / 1e9 if time_s is None else float(time_s),
            robot_mode=int(robot_mode),
        )

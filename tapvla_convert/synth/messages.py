"""Typed ROS messages for synthetic recordings, built for one format's typestore (ROS 2 Humble
for MCAP, ROS 1 Noetic for a bag) as the real drivers fill them (header stamps, encodings, CameraInfo,
JointState, FrankaState, TF), with their values checked (sizes, finite numbers)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from tapvla_convert.errors import RecordingError
from tapvla_convert.synth.writers import Format, typestore_for

Encoding = Literal["rgb8", "bgr8", "mono8"]
#: (stamp_ns, parent_frame, child_frame, translation xyz, quaternion xyzw)
TransformSpec = tuple[int, str, str, Sequence[float], Sequence[float]]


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

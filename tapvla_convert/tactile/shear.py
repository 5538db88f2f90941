"""The tactile signal: shear field, mean pooling and the base-image reset (DESIGN.md section 2, steps 1-3).

Pure functions plus one small stateful tracker, shared by the offline (ingest) and the
online (robot) paths so that both give the same numbers for the same inputs:

* :func:`to_gray` -- a decoded tactile image (RGB by default, BGR or grey) -> 8-bit grey.
* :func:`shear_field` -- dense optical flow ``(H, W, 2)`` float32 from the base image to the
  current one: ``field[v, u] = (du, dv)`` is the displacement in pixels of the gel point
  seen at pixel ``(u, v)`` of the base image; ``u`` runs along the columns (positive = right),
  ``v`` along the rows (positive = down).
* :func:`pooled_shear` -- that field mean-pooled to the ``rows x cols`` grid of
  :func:`~tapvla_convert.geometry.sensor.mean_pool` (cells tile the image, no padding).
* :class:`BaseTracker` -- which image is the base (the reset state machine, per finger).
* :class:`ShearEstimator` -- tracker + flow + pooling for one sensor: ``step()`` per frame.

Flow methods (``FlowParams.method``): ``farneback`` (the paper's; OpenCV
``calcOpticalFlowFarneback`` with the configured parameters, at ``FlowParams.scale`` of the
image size, a quarter by default), ``farneback_half`` (the same at half resolution) and
``dis`` (OpenCV's DIS flow, preset ``FlowParams.dis_preset``, full resolution by default). ``bench/flow_study.py`` measures them; the results and the
choice of the default are in ``docs/flow_parameters.md``.

The independent marker-tracking reference that judges this flow lives in :mod:`.markers`.
"""

from __future__ import annotations

import functools
import operator
import threading
from typing import NamedTuple

import cv2
import numpy as np

from tapvla_convert.config import FlowParams, GripperConfig, TactileConfig
from tapvla_convert.errors import ConfigError
from tapvla_convert.geometry.sensor import mean_pool, pool_cells

METHODS = ("farneback", "farneback_half", "dis")
CHANNEL_ORDERS = ("rgb", "bgr")

_DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}
_GRAY_CODES = {
    ("rgb", 3): cv2.COLOR_RGB2GRAY,
    ("bgr", 3): cv2.COLOR_BGR2GRAY,
    ("rgb", 4): cv2.COLOR_RGBA2GRAY,
    ("bgr", 4): cv2.COLOR_BGRA2GRAY,
}


# --------------------------------------------------------------------------- grey images


def to_gray(image: np.ndarray, channel_order: str = "rgb") -> np.ndarray:
    """A tactile image -> contiguous ``(H, W)`` uint8 grey (ITU-R BT.601 luma, as OpenCV).

    ``image`` is ``(H, W)`` or ``(H, W, 1)`` grey (returned as it is, without copying when
    already contiguous), or ``(H, W, 3|4)`` colour in ``channel_order`` ("rgb": images
    decoded from a recording; "bgr": OpenCV's own ``imread`` / ``VideoCapture``). uint16
    images are reduced to their high byte.
    """
    img = np.asarray(image)
    if channel_order not in CHANNEL_ORDERS:
        raise ValueError(f"channel_order must be one of {CHANNEL_ORDERS}, got {channel_order!r}")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ValueError(f"tactile image must be uint8 (or uint16), got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        return np.ascontiguousarray(img)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        return cv2.cvtColor(np.ascontiguousarray(img), _GRAY_CODES[(channel_order, img.shape[2])])
    raise ValueError(f"tactile image must be (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got shape {img.shape}")


# --------------------------------------------------------------------------- shear field


DEFAULT_SCALES = {"farneback": 0.25, "farneback_half": 0.5, "dis": 1.0}


def flow_scale(flow: FlowParams) -> float:
    """The image scale the flow is computed at: 0.5 for ``farneback_half``, else ``flow.scale``
    (``None``: the method's default, :data:`DEFAULT_SCALES`)."""
    if flow.method not in METHODS:
        raise ConfigError(f"flow method must be one of {METHODS}, got {flow.method!r}")
    if flow.method == "farneback_half" or flow.scale is None:
        scale = DEFAULT_SCALES[flow.method]
    else:
        scale = float(flow.scale)
    if not 0.0 < scale <= 1.0:
        raise ConfigError(f"flow scale must be in (0, 1], got {scale}")
    return scale


_local = threading.local()  # DIS objects are stateful and not thread-safe: one per thread and preset


def _dis(preset: str) -> cv2.DISOpticalFlow:
    if preset not in _DIS_PRESETS:
        raise ConfigError(f"DIS preset must be one of {sorted(_DIS_PRESETS)}, got {preset!r}")
    cache = getattr(_local, "dis", None)
    if cache is None:
        cache = _local.dis = {}
    if preset not in cache:
        cache[preset] = cv2.DISOpticalFlow_create(_DIS_PRESETS[preset])
    return cache[preset]


def _flow_at_scale(base: np.ndarray, current: np.ndarray, flow: FlowParams) -> np.ndarray:
    if flow.method == "dis":
        return _dis(flow.dis_preset).calc(base, current, None)
    return cv2.calcOpticalFlowFarneback(
        base, current, None, flow.pyr_scale, flow.levels, flow.winsize, flow.iterations, flow.poly_n, flow.poly_sigma, 0
    )


def _check_pair(base_gray: np.ndarray, current_gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    base, current = np.asarray(base_gray), np.asarray(current_gray)
    for name, img in (("base", base), ("current", current)):
        if img.ndim != 2 or img.dtype != np.uint8:
            raise ValueError(f"shear_field needs (H, W) uint8 grey images (see to_gray); the {name} image is {img.dtype} {img.shape}")
    if base.shape != current.shape:
        raise ValueError(f"base and current tactile images differ in size: {base.shape} vs {current.shape}")
    return np.ascontiguousarray(base), np.ascontiguousarray(current)


def _small_flow(base: np.ndarray, current: np.ndarray, flow: FlowParams, scale: float) -> np.ndarray:
    """The flow at ``scale`` (< 1), its vectors in full-size pixels: ``(hs, ws, 2)`` float32."""
    h, w = base.shape
    ws, hs = max(1, round(w * scale)), max(1, round(h * scale))
    small = _flow_at_scale(
        cv2.resize(base, (ws, hs), interpolation=cv2.INTER_AREA), cv2.resize(current, (ws, hs), interpolation=cv2.INTER_AREA), flow
    )
    # Scale the vectors on the small field: numpy broadcasting over a last axis of 2 is slow on the full one.
    small[..., 0] *= np.float32(w / ws)
    small[..., 1] *= np.float32(h / hs)
    return small


def shear_field(base_gray: np.ndarray, current_gray: np.ndarray, flow: FlowParams) -> np.ndarray:
    """Dense displacement ``(H, W, 2)`` float32 in pixels, (du, dv), from ``base_gray`` to ``current_gray``.

    At ``scale < 1`` both images are reduced (``INTER_AREA``) to ``round(scale * size)``, the
    flow is computed there (``winsize`` is in pixels of that scale), its vectors multiplied by
    the size ratio per axis (``1 / scale`` when the size divides) and upsampled bilinearly to
    the full size. Identical images give exactly zero (Farneback itself returns up to
    ~0.1 px on two copies of one noisy image). Deterministic: same inputs, same bytes.
    """
    base, current = _check_pair(base_gray, current_gray)
    scale = flow_scale(flow)
    h, w = base.shape
    if base is current or np.array_equal(base, current):
        return np.zeros((h, w, 2), dtype=np.float32)
    if scale == 1.0:
        return _flow_at_scale(base, current, flow)
    return cv2.resize(_small_flow(base, current, flow, scale), (w, h), interpolation=cv2.INTER_LINEAR)


def pooled_shear(base_gray: np.ndarray, current_gray: np.ndarray, flow: FlowParams, rows: int, cols: int) -> np.ndarray:
    """:func:`shear_field` mean-pooled to ``(rows, cols, 2)`` float32 (pixels; partial cells averaged over their pixels).

    At ``scale < 1`` the full-size field is not made: upsampling and pooling are both linear
    and separable, so together they are one small matrix per axis (:func:`_upsample_pool`)
    applied to the small field, 20x faster than upsampling 320x240 vectors (0.34 ms) and
    pooling them, and the same to ~1e-7 px.
    """
    base, current = _check_pair(base_gray, current_gray)
    scale = flow_scale(flow)
    if base is current or np.array_equal(base, current):
        return np.zeros((rows, cols, 2), dtype=np.float32)  # as shear_field: identical images, exactly no shear
    if scale == 1.0:
        return mean_pool(_flow_at_scale(base, current, flow), rows, cols).astype(np.float32)
    small = _small_flow(base, current, flow, scale)
    (h, w), (hs, ws) = base.shape, small.shape[:2]
    a_v, a_u_t = _upsample_pool(hs, h, rows), _upsample_pool(ws, w, cols).T
    # (rows, hs) @ (hs, ws * 2): pooled down the rows, both components at once; then across the columns.
    t = (a_v @ small.reshape(hs, ws * 2).astype(np.float64)).reshape(rows, ws, 2)
    return (t.transpose(0, 2, 1) @ a_u_t).transpose(0, 2, 1).astype(np.float32)


@functools.lru_cache(maxsize=32)
def _upsample_pool(small: int, full: int, cells: int) -> np.ndarray:
    """``(cells, small)``: OpenCV's bilinear upsampling of one axis from ``small`` to ``full`` pixels followed by
    the mean over each pooling cell of :func:`~.geometry.sensor.mean_pool` (read off by resizing an identity)."""
    up_t = cv2.resize(np.eye(small, dtype=np.float32), (full, small), interpolation=cv2.INTER_LINEAR).astype(np.float64)
    edges = pool_cells(full, cells)
    pool = np.zeros((cells, full))
    for i in range(cells):
        pool[i, edges[i]:edges[i + 1]] = 1.0 / (edges[i + 1] - edges[i])
    out = pool @ up_t.T
    out.flags.writeable = False
    return out


# --------------------------------------------------------------------------- base reset


class BaseTracker:
    """Which tactile image is the base ``I_r`` of one finger: the reset state machine.

    Rules, applied by :meth:`update` to each frame in time order:

    1. The first frame becomes the base (``reset`` is True for it: the base was set from it).
    2. A frame whose grasp state differs from the previous frame's is a *change*; it
       schedules a reset at ``t_change + settle_s``. A further change before that time
       re-schedules it from the latest change (the grasp has not settled yet).
    3. The first frame at or after the scheduled time becomes the base (``reset`` True),
       whatever the grasp state then is; with ``settle_s = 0`` that is the changing frame.

    So the shear at a reset frame is zero, and between resets it shows the load relative to
    the settled grasp (or release). Times are int nanoseconds and must not decrease.
    The base is a private read-only copy of the frame (callers may reuse their buffers).
    """

    def __init__(self, settle_s: float = 0.0) -> None:
        settle = float(settle_s)
        if not settle >= 0.0 or settle == float("inf"):
            raise ConfigError(f"grasp settle time must be a finite number >= 0 s, got {settle_s!r}")
        self.settle_ns = int(round(settle * 1e9))
        self.clear()

    def clear(self) -> None:
        """Forget everything (a new episode): the next frame becomes the base."""
        self._base: np.ndarray | None = None
        self._base_t_ns: int | None = None
        self._grasped: bool | None = None
        self._due_ns: int | None = None
        self._last_t_ns: int | None = None

    @property
    def base(self) -> np.ndarray | None:
        """The current base image (``None`` before the first frame)."""
        return self._base

    @property
    def base_t_ns(self) -> int | None:
        """Time stamp of the frame the base was taken from."""
        return self._base_t_ns

    @property
    def pending_reset_ns(self) -> int | None:
        """When the next reset is due (``None`` when none is scheduled)."""
        return self._due_ns

    def update(self, t_ns: int, image_gray: np.ndarray, grasped: bool) -> tuple[np.ndarray, bool]:
        """Feed one frame; returns ``(base image to measure this frame against, reset happened)``."""
        t = operator.index(t_ns)  # ints and numpy integers; floats are refused
        if self._last_t_ns is not None and t < self._last_t_ns:
            raise ValueError(f"tactile frame at t={t} ns comes before the previous one (t={self._last_t_ns} ns); frames must be in time order")
        self._last_t_ns = t
        state = bool(grasped)
        if self._base is None:
            self._grasped = state
            return self._set_base(t, image_gray), True
        if state != self._grasped:
            self._grasped = state
            self._due_ns = t + self.settle_ns
        if self._due_ns is not None and t >= self._due_ns:
            self._due_ns = None
            return self._set_base(t, image_gray), True
        return self._base, False

    def _set_base(self, t: int, image: np.ndarray) -> np.ndarray:
        base = np.array(image, copy=True, order="C")
        base.flags.writeable = False
        self._base, self._base_t_ns = base, t
        return base


# --------------------------------------------------------------------------- per sensor


class ShearStep(NamedTuple):
    """One frame's result: pooled shear ``(rows, cols, 2)`` float32 pixels (du, dv), and whether the base was reset."""

    pooled: np.ndarray
    reset: bool
    base_t_ns: int


class ShearEstimator:
    """Base tracking, flow and pooling for one tactile sensor; the offline and online paths both use it.

    >>> est = ShearEstimator.from_config(rig.tactile_sensor("left"), rig.gripper)  # doctest: +SKIP
    >>> step = est.step(t_ns, rgb_image, grasped)                                    # doctest: +SKIP
    """

    def __init__(
        self,
        flow: FlowParams,
        rows: int,
        cols: int,
        settle_s: float = 0.0,
        channel_order: str = "rgb",
        image_size: tuple[int, int] | None = None,
    ) -> None:
        flow_scale(flow)  # refuse an unknown method or scale now, not at the first frame
        if flow.method == "dis":
            _dis(flow.dis_preset)
        if channel_order not in CHANNEL_ORDERS:
            raise ValueError(f"channel_order must be one of {CHANNEL_ORDERS}, got {channel_order!r}")
        self.flow, self.rows, self.cols = flow, int(rows), int(cols)
        self.channel_order = channel_order
        self.image_size = image_size  # (width, height) the images must have, when known
        self.tracker = BaseTracker(settle_s)

    @classmethod
    def from_config(cls, sensor: TactileConfig, gripper: GripperConfig, channel_order: str = "rgb") -> ShearEstimator:
        """The estimator of a configured sensor: its flow, grid and image size, and the gripper's settle time."""
        return cls(
            sensor.flow, sensor.grid_rows, sensor.grid_cols, gripper.settle_s, channel_order, (sensor.image_width, sensor.image_height)
        )

    def reset(self) -> None:
        """Start a new episode: the next frame becomes the base."""
        self.tracker.clear()

    def step(self, t_ns: int, image: np.ndarray, grasped: bool) -> ShearStep:
        """One tactile frame -> its pooled shear against the current base (zero on a reset frame)."""
        gray = to_gray(image, self.channel_order)
        if self.image_size is not None and gray.shape != (self.image_size[1], self.image_size[0]):
            raise ValueError(
                f"tactile image is {gray.shape[1]} x {gray.shape[0]} px but the sensor is configured as "
                f"{self.image_size[0]} x {self.image_size[1]} (tactile[].image)"
            )
        base, reset = self.tracker.update(t_ns, gray, grasped)
        if reset:
            pooled = np.zeros((self.rows, self.cols, 2), dtype=np.float32)
        else:
            pooled = pooled_shear(base, gray, self.flow, self.rows, self.cols)
        assert self.tracker.base_t_ns is not None
        return ShearStep(pooled, reset, self.tracker.base_t_ns)

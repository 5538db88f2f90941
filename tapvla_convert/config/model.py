"""The rig config: load, validate (schema, then meaning), and turn into frozen dataclasses.

``load_rig(path)`` reads YAML with ``yaml.safe_load``, validates it against
``schemas/rig.schema.json`` before anything is built, checks what a schema cannot
(duplicate names, missing files, unit quaternions, the task regex, grid vs image),
reads the calibration files it names and returns a :class:`RigConfig` with defaults
filled in and absolute paths. Every mistake is a :class:`ConfigError` whose message
names the file and the place in the config, e.g.
``rig.yaml: cameras[1].intrinsics.fx: expected a number, got 'abc'``; all problems
found are reported together (up to ``MAX_REPORTED``).
"""

from __future__ import annotations

import copy
import difflib
import functools
import hashlib
import json
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from types import MappingProxyType
from typing import Any

import jsonschema
import numpy as np
from jsonschema.exceptions import ValidationError, best_match

from tapvla_convert.errors import CalibrationError, ConfigError, RecordingError
from tapvla_convert.geometry.calibration_io import (
    Intrinsics,
    Mount,
    make_intrinsics,
    mount_from_pose,
    read_camera_info_yaml,
    read_easy_handeye_yaml,
    read_extrinsics_yaml,
)
from tapvla_convert.geometry.sensor import SensorPlane
from tapvla_convert.geometry.transforms import UNIT_TOLERANCE, make_transform, normalize_quaternion
from tapvla_convert.util.resources import data_dir, resolve_path
from tapvla_convert.util.yamlfile import read_yaml

#: At most this many problems are listed in one error; the rest are counted.
MAX_REPORTED = 10

SCHEMA_FILE = "rig.schema.json"

_AXIS_OF = {"+x": "x", "-x": "x", "+y": "y", "-y": "y"}

Place = tuple[str | int, ...]  # a place in the config: its keys and list indices


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class StreamSource:
    """One recorded stream: where its messages are and how a value is taken at a grid time."""

    topic: str
    type: str
    field: str | None = None
    stamp: str = "header"
    policy: str = "nearest"
    tolerance_s: float = 0.05
    names: tuple[str, ...] | None = None
    reduce: str = "none"
    scale: float = 1.0

    @property
    def ros2_type(self) -> str:
        """The type in ROS 2 spelling (``pkg/msg/Name``), whatever the config wrote."""
        return ros2_type(self.type)


@dataclass(frozen=True)
class RobotConfig:
    urdf: Path
    base_frame: str
    arm_joints: tuple[str, ...]
    finger_joint: str | None = None
    finger_joint_per_width: float = 0.5


@dataclass(frozen=True)
class GraspRule:
    """Grasped when the ``source`` stream is ``when`` (above | below) ``threshold``."""

    source: str
    threshold: float
    when: str

    def grasped(self, values: np.ndarray) -> np.ndarray:
        """Boolean grasp state of each value."""
        v = np.asarray(values, dtype=np.float64)
        return v > self.threshold if self.when == "above" else v < self.threshold


@dataclass(frozen=True)
class GripperConfig:
    grasped: GraspRule
    width: StreamSource | None = None
    command: StreamSource | None = None
    force: StreamSource | None = None
    settle_s: float = 0.0

    @property
    def grasp_stream(self) -> StreamSource:
        """The stream the grasp rule reads (the schema and checks guarantee it is present)."""
        stream = getattr(self, self.grasped.source)
        assert stream is not None
        return stream


@dataclass(frozen=True, eq=False)
class CameraConfig:
    """A camera view. ``intrinsics`` is ``None`` when it comes from ``camera_info_topic``."""

    name: str
    stream: StreamSource
    mount: Mount
    intrinsics: Intrinsics | None = None
    camera_info_topic: str | None = None
    intrinsics_file: Path | None = None
    mount_file: Path | None = None

    @property
    def topic(self) -> str:
        return self.stream.topic


@dataclass(frozen=True)
class FlowParams:
    """Optical-flow settings; the defaults are the measured choice of docs/flow_parameters.md
    (Farneback at quarter resolution, window 7 = the marker spacing there)."""

    method: str = "farneback"
    scale: float | None = None  # None: the method's own (farneback 0.25, farneback_half 0.5, dis 1.0)
    pyr_scale: float = 0.5
    levels: int = 3
    winsize: int = 7
    iterations: int = 3
    poly_n: int = 5
    poly_sigma: float = 1.1
    dis_preset: str = "medium"


@dataclass(frozen=True)
class TactileConfig:
    """A tactile sensor: its stream, gel pose on ``link`` (T_link_sensor), image geometry, grid, flow."""

    name: str
    stream: StreamSource
    link: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    image_width: int
    image_height: int
    m_per_px: float
    u_axis: str = "+x"
    v_axis: str = "-y"
    grid_rows: int = 6
    grid_cols: int = 8
    flow: FlowParams = field(default_factory=FlowParams)
    silent_policy: str = "split"  # frames where the stream is stale: hold | invalid | split (see docs/sync.md)

    @property
    def T_link_sensor(self) -> np.ndarray:
        """4x4 pose of the gel (sensor) frame in ``link``."""
        return make_transform(self.rotation, self.translation)

    @property
    def plane(self) -> SensorPlane:
        return SensorPlane(self.image_width, self.image_height, self.m_per_px, self.u_axis, self.v_axis)


@dataclass(frozen=True)
class ActionConfig:
    joints: str = "delta_next"
    gripper: str = "command"
    source: StreamSource | None = None
    threshold: float | None = None


@dataclass(frozen=True)
class SyncConfig:
    stale_policy: str = "drop"
    start: str = "all_streams"
    min_episode_frames: int = 10
    clock_jump_s: float = 1.0


@dataclass(frozen=True)
class TaskConfig:
    source: str = "filename"
    pattern: str | None = None
    metadata_key: str = "task"
    mapping: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}), hash=False)
    instructions: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}), hash=False)

    def task_for(self, recording: str | PurePath, metadata: Mapping[str, Any] | None = None) -> str:
        """The task of a recording (a path or file name), by the configured rule."""
        name = PurePath(recording).name
        if self.source == "filename":
            assert self.pattern is not None
            m = re.search(self.pattern, name)
            if m is None or not m.group("task"):
                raise RecordingError(
                    f"recording {name}: its name does not match task.pattern {self.pattern!r}; fix the pattern or use task.source: map"
                )
            return _checked_task(m.group("task"), name, "task.pattern")
        if self.source == "metadata":
            value = (metadata or {}).get(self.metadata_key)
            if not isinstance(value, str) or not value:
                raise RecordingError(f"recording {name}: no metadata entry {self.metadata_key!r} naming its task (task.metadata_key)")
            return _checked_task(value, name, f"its metadata entry {self.metadata_key!r}")
        stem = _recording_stem(name)
        if stem not in self.mapping:
            raise RecordingError(f"recording {name}: {stem!r} is not in task.map; add it")
        return _checked_task(self.mapping[stem], name, f"task.map.{stem}")

    def instruction(self, task: str) -> str:
        """The language instruction of a task (its name when none is configured)."""
        return self.instructions.get(task, task)


@dataclass(frozen=True)
class AnnotationConfig:
    drawn_length_m: float = 0.012
    percentile: float = 95.0
    clip_factor: float = 2.0
    colormap: str = "turbo"


@dataclass(frozen=True)
class SplitConfig:
    """Marker topic whose messages end one episode and start the next."""

    topic: str
    type: str | None = None
    stamp: str = "log"


@dataclass(frozen=True)
class RigConfig:
    """A validated rig config, defaults filled in, paths absolute, calibration files read."""

    source: str
    base: Path | None
    version: int
    fps: int
    robot: RobotConfig
    joint_state: StreamSource
    gripper: GripperConfig
    cameras: tuple[CameraConfig, ...]
    tactile: tuple[TactileConfig, ...]
    action: ActionConfig
    sync: SyncConfig
    task: TaskConfig
    annotation: AnnotationConfig
    msg_paths: tuple[Path, ...] = ()
    split: SplitConfig | None = None
    raw: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)
    files: tuple[Path, ...] = field(default=(), compare=False, hash=False, repr=False)

    def camera(self, name: str) -> CameraConfig:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise ConfigError(f"{self.source}: no camera named {name!r} (cameras: {', '.join(c.name for c in self.cameras)})")

    def tactile_sensor(self, name: str) -> TactileConfig:
        for sensor in self.tactile:
            if sensor.name == name:
                return sensor
        raise ConfigError(f"{self.source}: no tactile sensor named {name!r} (tactile: {', '.join(t.name for t in self.tactile)})")

    def digest(self) -> str:
        """sha256 of the config (canonical JSON) and of every file it names, in a fixed order.

        Only file contents count, not where they are, so moving a rig folder keeps the digest.
        """
        h = hashlib.sha256()
        h.update(canonical_json(self.raw).encode("utf-8"))
        for path in self.files:
            for member in _files_under(path):
                rel = member.relative_to(path).as_posix() if member != path else ""
                h.update(b"\0file\0" + rel.encode("utf-8") + b"\0")
                try:
                    content = member.read_bytes()
                except OSError as exc:
                    raise ConfigError(f"{self.source}: cannot read {member}, which the rig config names: {exc}") from None
                h.update(hashlib.sha256(content).digest())
        return h.hexdigest()


def ros2_type(name: str) -> str:
    """``pkg/Name`` -> ``pkg/msg/Name``; ROS 2 spellings are returned as they are."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def canonical_json(data: Any) -> str:
    """One spelling of a JSON-like value: sorted keys, no spaces, no NaN."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def _files_under(path: Path) -> list[Path]:
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]


_CONTROL_CHAR = re.compile(r"[\x00-\x1f\x7f]")


def _checked_task(task: str, recording: str, rule: str) -> str:
    """A task name is kept as written, ``/``, ``..`` and drive letters included: it is the text of the
    dataset's task table, and files named after it use ``workspace.safe_name``. A control character
    (NUL, a newline) is refused: a task is one line of text."""
    bad = _CONTROL_CHAR.search(task)
    if bad is not None:
        raise RecordingError(f"recording {recording}: its task {task!r} (from {rule}) holds the control character "
                             f"{bad.group()!r} at position {bad.start()}; a task name is one line of text: fix {rule}")
    return task


def _recording_stem(name: str) -> str:
    """A recording's name without its container extension (``run_017.mcap`` -> ``run_017``)."""
    for ext in (".mcap", ".bag", ".db3"):
        if name.endswith(ext):
            return name[: -len(ext)]
    return name


# --------------------------------------------------------------------------- loading


def load_rig(path: Path) -> RigConfig:
    """Read, validate and build the rig config in the YAML file ``path``."""
    path = Path(path)
    source = str(path)
    data = read_yaml(path, "rig config", ConfigError)
    if not isinstance(data, dict):
        got = "an empty file" if data is None else f"{_kind(data)}"
        raise ConfigError(f"{source}: a rig config must be a YAML mapping of keys (fps, robot, cameras, ...), got {got}")
    return load_rig_dict(data, path.absolute().parent, source)


def load_rig_dict(data: Mapping[str, Any], base: Path | None = None, source: str = "<rig config>") -> RigConfig:
    """Validate and build a rig config given as a dict; relative paths are taken from ``base`` (else the cwd)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: a rig config must be a mapping, got {_kind(data)}")
    raw = copy.deepcopy(dict(data))
    base = Path(base).absolute() if base is not None else None
    for check in (_plain_data_problems, _schema_problems, lambda d: _semantic_problems(d, base)):
        problems = list(check(raw))
        if problems:
            raise _error(source, problems)
    problems: list[tuple[Place, str]] = []  # what the calibration files it names get wrong
    rig = _build(raw, base, source, problems)
    if rig is None:
        raise _error(source, problems, CalibrationError)
    return rig


def _error(source: str, problems: list[tuple[Place, str]], cls: type[ConfigError] = ConfigError) -> ConfigError:
    """One error listing the problems, sorted by place, at most ``MAX_REPORTED`` of them."""
    unique = sorted(set(problems), key=lambda pm: (_path_key(pm[0]), pm[1]))
    lines = [f"{format_path(p)}: {m}" for p, m in unique[:MAX_REPORTED]]
    if len(unique) > MAX_REPORTED:
        lines.append(f"... and {len(unique) - MAX_REPORTED} more")
    if len(unique) == 1:
        return cls(f"{source}: {lines[0]}")
    return cls(f"{source}: {len(unique)} problems in the rig config:\n  " + "\n  ".join(lines))


def format_path(path: Sequence[str | int]) -> str:
    """``('cameras', 1, 'intrinsics', 'fx')`` -> ``cameras[1].intrinsics.fx``."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _path_key(path: Place) -> tuple[tuple[int, int | str], ...]:
    return tuple((0, p) if isinstance(p, int) else (1, p) for p in path)


# --------------------------------------------------------------------------- schema


@functools.cache
def rig_schema() -> dict[str, Any]:
    """The rig config's JSON Schema (``schemas/rig.schema.json``)."""
    path = data_dir("schemas") / SCHEMA_FILE
    schema = json.loads(path.read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return schema


@functools.cache
def _validator() -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(rig_schema())


def _def(name: str) -> dict[str, Any]:
    return rig_schema()["$defs"][name]


def _filled(section: Mapping[str, Any] | None, node: str | Mapping[str, Any]) -> dict[str, Any]:
    """``section`` with the defaults of its schema ``node`` (a ``$defs`` name or a subschema) filled in.

    The schema is the one source of defaults; the code holds only those that depend on context.
    """
    props = (_def(node) if isinstance(node, str) else node).get("properties", {})
    defaults = {k: copy.deepcopy(v["default"]) for k, v in props.items() if "default" in v}
    return {**defaults, **(section or {})}


def _tactile_part(name: str) -> dict[str, Any]:
    return _def("tactile")["properties"][name]


def _plain_data_problems(data: Any, path: Place = ()) -> Iterator[tuple[Place, str]]:
    """YAML quirks the schema cannot see: non-text keys (``017:``, ``yes:``) and NaN / infinity."""
    if isinstance(data, dict):
        for key, value in data.items():
            if not isinstance(key, str):
                yield path, f"key {key!r} must be text; quote it ('{key}')"
            else:
                yield from _plain_data_problems(value, path + (key,))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            yield from _plain_data_problems(value, path + (i,))
    elif isinstance(data, float) and not math.isfinite(data):
        yield path, f"expected a finite number, got {data}"


def _schema_problems(data: Mapping[str, Any]) -> Iterator[tuple[Place, str]]:
    for error in _validator().iter_errors(data):
        yield from _translate(error)


def _translate(error: ValidationError) -> Iterator[tuple[Place, str]]:
    """One jsonschema error -> short human problems at their place in the config."""
    path: Place = tuple(error.absolute_path)
    kind, value, inst = error.validator, error.validator_value, error.instance
    if kind == "oneOf":
        yield from _translate_one_of(error)
    elif kind == "required":
        # A conditional requirement (if/then) carries its reason in the then-block's description.
        conditional = "then" in error.absolute_schema_path and isinstance(error.schema, dict)
        why = f" ({error.schema['description']})" if conditional and "description" in error.schema else ""
        for key in value:
            if isinstance(inst, dict) and key not in inst:
                yield path, f"missing required key {key!r}{why}"
    elif kind == "additionalProperties":
        allowed = sorted(error.schema.get("properties", {}))
        for key in inst:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
                hint = f"; did you mean {close[0]!r}?" if close else f"; allowed keys: {', '.join(allowed)}"
                yield path, f"unknown key {key!r}{hint}"
    elif kind == "type":
        yield path, f"expected {_type_words(value)}, got {_show(inst)}{_yaml_number_hint(value, inst)}"
    elif kind == "enum":
        close = difflib.get_close_matches(str(inst), [str(v) for v in value], n=1) if isinstance(inst, str) else []
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        yield path, f"expected one of {', '.join(map(_show, value))}; got {_show(inst)}{hint}"
    elif kind == "const":
        yield path, f"expected {_show(value)}, got {_show(inst)}"
    elif kind in _BOUNDS:
        yield path, f"expected a number {_BOUNDS[kind]} {value}, got {_show(inst)}"
    elif kind in ("minItems", "maxItems") and error.schema.get("minItems") == error.schema.get("maxItems"):
        yield path, f"expected exactly {value} items, got {len(inst)}"
    elif kind == "minItems":
        yield path, f"expected at least {value} item{'s' if value != 1 else ''}, got {len(inst) or 'none'}"
    elif kind == "maxItems":
        yield path, f"expected at most {value} items, got {len(inst)}"
    elif kind == "uniqueItems":
        dup = next((x for i, x in enumerate(inst) if x in inst[:i]), None)
        yield path, f"items must be unique; {_show(dup)} appears more than once"
    elif kind == "minLength":
        yield path, "must not be empty"
    elif kind == "minProperties":
        yield path, f"expected at least {value} entr{'ies' if value != 1 else 'y'}, got none"
    elif kind == "pattern":
        yield path, f"expected {_pattern_words().get(value, f'text matching {value!r}')}, got {_show(inst)}"
    else:
        yield path, best_match([error]).message


_BOUNDS = {"minimum": ">=", "maximum": "<=", "exclusiveMinimum": ">", "exclusiveMaximum": "<"}

_TYPE_WORDS = {
    "number": "a number",
    "integer": "an integer",
    "string": "text",
    "boolean": "true or false",
    "array": "a list",
    "object": "a mapping",
    "null": "nothing",
}


@functools.cache
def _pattern_words() -> dict[str, str]:
    """What each schema pattern means, in words (a regex in a message helps nobody)."""
    defs = rig_schema()["$defs"]
    return {
        defs["identifier"]["pattern"]: "a name of letters, digits and '_' that starts with a letter",
        defs["topic"]["pattern"]: "a ROS topic name starting with '/' (e.g. /camera/color/image_raw)",
        defs["msg_type"]["pattern"]: "a ROS message type such as sensor_msgs/msg/Image (or sensor_msgs/Image)",
        defs["field_path"]["pattern"]: "a field path such as 'position', 'q' or 'pose.position.x'",
        defs["annotation"]["properties"]["colormap"]["pattern"]: "a matplotlib colormap name such as 'turbo'",
    }


def _type_words(types: str | list[str]) -> str:
    names = [types] if isinstance(types, str) else list(types)
    return " or ".join(_TYPE_WORDS.get(t, t) for t in names)


def _kind(value: Any) -> str:
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return _show(value)


def _show(value: Any) -> str:
    """A config value as a message shows it: text quoted and cut short, containers by kind."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "nothing (null)"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _yaml_number_hint(types: str | list[str], value: Any) -> str:
    """YAML 1.1 reads ``6e-5`` (no decimal point) as text; say so when that is the cause."""
    wants_number = {"number", "integer"} & set([types] if isinstance(types, str) else types)
    if wants_number and isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return ""
        return " (YAML reads a number like 6e-5 without a decimal point as text; write 6.0e-5)"
    return ""


def _translate_one_of(error: ValidationError) -> Iterator[tuple[Place, str]]:
    """A oneOf failure reduced to the branch the user meant, picked by the keys they wrote.

    Each branch is a mapping told apart by its required keys; the keys of the instance
    that only one branch requires say which branch was meant.
    """
    path: Place = tuple(error.absolute_path)
    branches: list[dict[str, Any]] = error.validator_value
    inst = error.instance
    required = [set(b.get("required", ())) for b in branches]
    if not all(required):
        yield path, best_match([error]).message
        return
    choices = " or ".join("{" + ", ".join(b.get("required", ())) + "}" for b in branches)
    if not isinstance(inst, dict):
        yield path, f"expected a mapping with {choices}, got {_show(inst)}"
        return
    keys = set(inst)
    distinct = [req - set().union(*(r for j, r in enumerate(required) if j != i)) for i, req in enumerate(required)]
    meant = [i for i, d in enumerate(distinct) if d & keys]
    if not meant:
        overlap = [len(req & keys) for req in required]
        best = max(overlap)
        meant = [i for i, n in enumerate(overlap) if n == best] if best else []
        if len(meant) != 1:
            yield path, f"expected one of {choices}; got {', '.join(sorted(map(str, keys))) or 'nothing'}"
            return
    if len(meant) > 1:
        given = sorted(k for i in meant for k in distinct[i] & keys)
        yield path, f"expected exactly one of {choices}; got {', '.join(given)} together"
        return
    branch_errors = [e for e in error.context if e.relative_schema_path[0] == meant[0]]
    if not branch_errors:  # valid under several branches
        yield path, f"expected exactly one of {choices}"
        return
    for sub in branch_errors:
        yield from _translate(sub)


# --------------------------------------------------------------------------- meaning


def _semantic_problems(data: Mapping[str, Any], base: Path | None) -> Iterator[tuple[Place, str]]:
    """What the schema cannot say. Runs on a schema-valid config only."""
    yield from _name_problems(data)
    yield from _file_problems(data, base)
    yield from _quaternion_problems(data)
    yield from _task_problems(data.get("task", {}))
    yield from _tactile_problems(data["tactile"])
    yield from _stream_problems(data)
    yield from _distortion_problems(data["cameras"])


def _name_problems(data: Mapping[str, Any]) -> Iterator[tuple[Place, str]]:
    seen: dict[str, str] = {}
    for group in ("cameras", "tactile"):
        for i, entry in enumerate(data[group]):
            name, where = entry["name"], format_path((group, i))
            if name in seen:
                yield (group, i, "name"), f"{name!r} is already the name of {seen[name]}; names must be unique"
            else:
                seen[name] = where


def _named_files(data: Mapping[str, Any]) -> Iterator[tuple[Place, str, bool]]:
    """Every file (``False``) or folder (``True``) the config names, with its place."""
    yield ("robot", "urdf"), data["robot"]["urdf"], False
    for i, cam in enumerate(data["cameras"]):
        for part in ("intrinsics", "mount"):
            if "file" in cam[part]:
                yield ("cameras", i, part, "file"), cam[part]["file"], False
    for i, folder in enumerate(data.get("msg_paths", [])):
        yield ("msg_paths", i), folder, True


def _resolve(value: str, base: Path | None) -> Path:
    try:
        path = resolve_path(value, base)
    except (ValueError, IndexError):
        raise ConfigError(f"{value!r} names no shipped folder; 'pkg:' paths start with schemas/, calibration/ or examples/") from None
    return path if path.is_absolute() else Path.cwd() / path


def _file_problems(data: Mapping[str, Any], base: Path | None) -> Iterator[tuple[Place, str]]:
    for where, value, is_dir in _named_files(data):
        try:
            path = _resolve(value, base)
        except ConfigError as exc:
            yield where, str(exc)
            continue
        if is_dir and not path.is_dir():
            yield where, f"folder not found: {path}" + (f" (from {value!r})" if value != str(path) else "")
        elif not is_dir and not path.is_file():
            yield where, f"file not found: {path}" + (f" (from {value!r})" if value != str(path) else "")


def _quaternion_problems(data: Mapping[str, Any]) -> Iterator[tuple[Place, str]]:
    places: list[tuple[Place, list[float]]] = []
    for i, cam in enumerate(data["cameras"]):
        if "rotation" in cam["mount"]:
            places.append((("cameras", i, "mount", "rotation"), cam["mount"]["rotation"]))
    for i, sensor in enumerate(data["tactile"]):
        if "T_link_sensor" in sensor:
            places.append((("tactile", i, "T_link_sensor", "rotation"), sensor["T_link_sensor"]["rotation"]))
    for where, q in places:
        norm = math.sqrt(sum(x * x for x in q))
        if abs(norm - 1.0) > UNIT_TOLERANCE:
            yield where, f"quaternion {q} has length {norm:.6g}; expected unit length (within {UNIT_TOLERANCE:g}) in order [qx, qy, qz, qw]"


def _task_problems(task: Mapping[str, Any]) -> Iterator[tuple[Place, str]]:
    if "pattern" in task:
        try:
            compiled = re.compile(task["pattern"])
        except re.error as exc:
            yield ("task", "pattern"), f"not a valid regular expression: {exc}"
        else:
            if "task" not in compiled.groupindex:
                yield ("task", "pattern"), f"needs a named group (?P<task>...) that captures the task; got {task['pattern']!r}"
    instructions = task.get("instructions", {})
    if instructions:
        for rec, name in task.get("map", {}).items():
            if name not in instructions:
                yield ("task", "map", rec), f"task {name!r} has no entry in task.instructions (tasks there: {', '.join(instructions)})"


def _tactile_problems(sensors: Sequence[Mapping[str, Any]]) -> Iterator[tuple[Place, str]]:
    for i, s in enumerate(sensors):
        w, h = s["image"]["width"], s["image"]["height"]
        grid = _filled(s.get("grid"), _tactile_part("grid"))
        if grid["rows"] > h or grid["cols"] > w:
            yield ("tactile", i, "grid"), f"{grid['rows']} x {grid['cols']} cells (rows x cols) do not fit a {w} x {h} image"
        axes = _filled(s.get("axes"), _tactile_part("axes"))
        if _AXIS_OF[axes["u"]] == _AXIS_OF[axes["v"]]:
            yield ("tactile", i, "axes"), f"u {axes['u']!r} and v {axes['v']!r} run along the same sensor axis; one must be x, the other y"
        flow = s.get("flow", {})
        if flow.get("method") == "farneback_half" and flow.get("scale", 0.5) != 0.5:
            yield ("tactile", i, "flow", "scale"), "farneback_half runs at scale 0.5; leave scale out, or use farneback with this scale"


def _stream_problems(data: Mapping[str, Any]) -> Iterator[tuple[Place, str]]:
    gripper, action = data["gripper"], data.get("action", {})
    src = gripper["grasped"]["source"]
    if src not in gripper:
        yield ("gripper", "grasped", "source"), f"the grasp rule reads {src!r} but gripper.{src} is not given"
    wanted = {"command": "command", "width_threshold": "width"}.get(action.get("gripper", "command"))
    if wanted and wanted not in gripper:
        yield ("action", "gripper"), f"{action.get('gripper', 'command')!r} needs gripper.{wanted}; give it, or set action.gripper: none"
    if action.get("gripper") == "width_threshold" and "threshold" not in action and src != "width":
        yield ("action",), "missing required key 'threshold' (the width for 'width_threshold'; the grasp rule does not read the width)"
    if gripper.get("command", {}).get("policy") in ("interpolate", "corners"):
        yield ("gripper", "command", "policy"), "a gripper command is never interpolated; use hold or nearest"
    arm = data["robot"]["arm_joints"]
    for where, stream in ((("joint_state",), data["joint_state"]), (("action", "source"), action.get("source"))):
        if stream and "names" in stream:
            lacking = [j for j in arm if j not in stream["names"]]
            if lacking:
                joints = ", ".join(map(repr, lacking))
                yield where + ("names",), f"lacks arm joint{'s' if len(lacking) > 1 else ''} {joints} of robot.arm_joints"


def _distortion_problems(cameras: Sequence[Mapping[str, Any]]) -> Iterator[tuple[Place, str]]:
    limits = {"plumb_bob": 5, "rational_polynomial": 8}
    for i, cam in enumerate(cameras):
        intr = cam["intrinsics"]
        if "fx" in intr:
            model = intr.get("distortion_model", "plumb_bob")
            n = len(intr.get("distortion", []))
            if n > limits[model]:
                yield ("cameras", i, "intrinsics", "distortion"), f"{model} takes at most {limits[model]} coefficients, got {n}"


# --------------------------------------------------------------------------- building


def _stream(section: Mapping[str, Any], def_name: str, **defaults: Any) -> StreamSource:
    s = {**defaults, **_filled(section, def_name)}
    return StreamSource(
        topic=s["topic"],
        type=s["type"],
        field=s.get("field"),
        stamp=s.get("stamp", "header"),
        policy=s.get("policy", "nearest"),
        tolerance_s=float(s.get("tolerance_s", 0.05)),
        names=tuple(s["names"]) if "names" in s else None,
        reduce=s.get("reduce", "none"),
        scale=float(s.get("scale", 1.0)),
    )


#: Per-stream defaults that differ by role (the shared source schema cannot hold them).
_GRIPPER_DEFAULTS = {
    "width": {"policy": "corners", "tolerance_s": 0.1},  # a gripper stops and starts: see sync.take_at
    "command": {"policy": "hold", "tolerance_s": 1.0},
    "force": {"policy": "interpolate", "tolerance_s": 0.1},
}


def _calibration(problems: list[tuple[Place, str]], place: Place, read: Any, *args: Any, **kwargs: Any) -> Any:
    """Call a calibration reader; a failure becomes a problem at ``place`` in the config."""
    try:
        return read(*args, **kwargs)
    except CalibrationError as exc:
        problems.append((place, str(exc)))
        return None


def _build_camera(i: int, c: Mapping[str, Any], base: Path | None, problems: list[tuple[Place, str]]) -> CameraConfig | None:
    where: Place = ("cameras", i)
    stream = _stream({k: v for k, v in c.items() if k not in ("name", "intrinsics", "mount")}, "camera")
    intr_spec, mount_spec = c["intrinsics"], c["mount"]
    intrinsics, intr_file, topic = None, None, intr_spec.get("camera_info_topic")
    if "file" in intr_spec:
        intr_file = _resolve(intr_spec["file"], base)
        intrinsics = _calibration(problems, where + ("intrinsics", "file"), read_camera_info_yaml, intr_file)
    elif "fx" in intr_spec:
        s = _filled(intr_spec, _def("intrinsics")["oneOf"][2])
        k = [s["fx"], 0.0, s["cx"], 0.0, s["fy"], s["cy"], 0.0, 0.0, 1.0]
        place = where + ("intrinsics",)
        intrinsics = _calibration(
            problems, place, make_intrinsics, s["width"], s["height"], k, s["distortion"], s["distortion_model"], format_path(place)
        )
    mount_file = _resolve(mount_spec["file"], base) if "file" in mount_spec else None
    convention = mount_spec.get("child_convention", "optical")
    if "key" in mount_spec:
        mount = _calibration(problems, where + ("mount",), read_extrinsics_yaml, mount_file, mount_spec["key"])
    elif mount_file is not None:
        mount = _calibration(problems, where + ("mount",), read_easy_handeye_yaml, mount_file, convention)
    else:
        mount = _calibration(
            problems, where + ("mount",), mount_from_pose, mount_spec["parent"], mount_spec["translation"], mount_spec["rotation"],
            child_convention=convention, where=format_path(where + ("mount",)),
        )
    if mount is None or (intrinsics is None and topic is None):
        return None
    return CameraConfig(c["name"], stream, mount, intrinsics, topic, intr_file, mount_file)


def _build_tactile(s: Mapping[str, Any]) -> TactileConfig:
    stream_keys = ("topic", "type", "stamp", "policy", "tolerance_s")
    stream = _stream({k: s[k] for k in stream_keys if k in s}, "tactile")
    if "frame" in s:
        link, t, q = s["frame"], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    else:
        link, pose = s["link"], s["T_link_sensor"]
        x, y, z = (float(v) for v in pose["translation"])
        qx, qy, qz, qw = (float(v) for v in normalize_quaternion(pose["rotation"]))  # checked near-unit already
        t, q = (x, y, z), (qx, qy, qz, qw)
    axes = _filled(s.get("axes"), _tactile_part("axes"))
    grid = _filled(s.get("grid"), _tactile_part("grid"))
    f = _filled(s.get("flow"), "flow")
    flow = FlowParams(
        method=f["method"],
        scale=float(f["scale"]) if "scale" in f else None,
        pyr_scale=float(f["pyr_scale"]),
        levels=int(f["levels"]),
        winsize=int(f["winsize"]),
        iterations=int(f["iterations"]),
        poly_n=int(f["poly_n"]),
        poly_sigma=float(f["poly_sigma"]),
        dis_preset=f["dis_preset"],
    )
    return TactileConfig(
        name=s["name"],
        stream=stream,
        link=link,
        translation=t,
        rotation=q,
        image_width=int(s["image"]["width"]),
        image_height=int(s["image"]["height"]),
        m_per_px=float(s["m_per_px"]),
        u_axis=axes["u"],
        v_axis=axes["v"],
        grid_rows=int(grid["rows"]),
        grid_cols=int(grid["cols"]),
        flow=flow,
        silent_policy=s.get("silent_policy", "split"),
    )


def _build_gripper(g: Mapping[str, Any]) -> GripperConfig:
    streams = {
        role: _stream(g[role], "scalar_source", **_GRIPPER_DEFAULTS[role]) for role in ("width", "command", "force") if role in g
    }
    rule = g["grasped"]
    when = rule.get("when", "below" if rule["source"] == "width" else "above")
    return GripperConfig(
        grasped=GraspRule(rule["source"], float(rule["threshold"]), when),
        settle_s=float(_filled(g, "gripper")["settle_s"]),
        **streams,
    )


def _build_action(a: Mapping[str, Any], gripper: GripperConfig) -> ActionConfig:
    s = _filled(a, "action")
    threshold = s.get("threshold")
    if s["gripper"] == "width_threshold" and threshold is None:
        threshold = gripper.grasped.threshold  # the semantic check made sure the rule reads the width
    return ActionConfig(
        joints=s["joints"],
        gripper=s["gripper"],
        source=_stream(s["source"], "joint_state") if "source" in s else None,
        threshold=float(threshold) if threshold is not None else None,
    )


def _build_task(t: Mapping[str, Any]) -> TaskConfig:
    s = _filled(t, "task")
    return TaskConfig(
        source=s["source"],
        pattern=s.get("pattern"),
        metadata_key=s["metadata_key"],
        mapping=MappingProxyType(dict(s.get("map", {}))),
        instructions=MappingProxyType(dict(s["instructions"])),
    )


def _build_annotation(a: Mapping[str, Any] | None) -> AnnotationConfig:
    s = _filled(a, "annotation")
    return AnnotationConfig(float(s["drawn_length_m"]), float(s["percentile"]), float(s["clip_factor"]), s["colormap"])


def _build(data: Mapping[str, Any], base: Path | None, source: str, problems: list[tuple[Place, str]]) -> RigConfig | None:
    top = {"version": 1, "msg_paths": [], **data}
    r = _filled(data["robot"], "robot")
    robot = RobotConfig(
        urdf=_resolve(r["urdf"], base),
        base_frame=r["base_frame"],
        arm_joints=tuple(r["arm_joints"]),
        finger_joint=r.get("finger_joint"),
        finger_joint_per_width=float(r["finger_joint_per_width"]),
    )
    cameras = [_build_camera(i, c, base, problems) for i, c in enumerate(data["cameras"])]
    if problems:
        return None
    gripper = _build_gripper(data["gripper"])
    split = None
    if "split" in data:
        sp = _filled(data["split"], "split")
        split = SplitConfig(sp["topic"], sp.get("type"), sp["stamp"])
    msg_paths = tuple(_resolve(p, base) for p in top["msg_paths"])
    files = tuple(_resolve(value, base) for _, value, _ in _named_files(data))
    return RigConfig(
        source=source,
        base=base,
        version=int(top["version"]),
        fps=int(data["fps"]),
        robot=robot,
        joint_state=_stream(data["joint_state"], "joint_state"),
        gripper=gripper,
        cameras=tuple(c for c in cameras if c is not None),
        tactile=tuple(_build_tactile(s) for s in data["tactile"]),
        action=_build_action(data.get("action", {}), gripper),
        sync=SyncConfig(**_filled(data.get("sync"), "sync")),
        task=_build_task(data["task"]),
        annotation=_build_annotation(data.get("annotation")),
        msg_paths=msg_paths,
        split=split,
        raw=data,
        files=files,
    )


"""A draft rig config from what recordings hold (:mod:`.report`).

``scaffold_config`` turns one or more reports into a draft rig config (the structure of
``schemas/rig.schema.json``) whose unknowns are strings starting with ``FILL ME``;
``write_scaffold`` writes it as YAML with a header comment.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from tapvla_convert.errors import ConfigError
from tapvla_convert.inspect.report import CAMERA_INFO, COMPRESSED, FRANKA_STATE, IMAGE, JOINT_STATE, InspectReport, TopicReport

#: The prefix of every value the scaffold cannot know.
FILL = "FILL ME"
SCALAR_COMMANDS = ("std_msgs/msg/Float64", "std_msgs/msg/Float32", "std_msgs/msg/Bool")
TACTILE_WORDS = ("gelsight", "tactile", "digit")
_GENERIC_PARTS = {
    "image", "image_raw", "image_color", "image_rect", "image_rect_color", "image_rect_raw", "raw",
    "compressed", "color", "rgb", "camera", "cam", "images", "sensor", "data",
}


def _fill(what: str) -> str:
    return f"{FILL}: {what}"


def _merged_topics(reports: Sequence[InspectReport]) -> dict[str, TopicReport]:
    out: dict[str, TopicReport] = {}
    for report in reports:
        for t in report.topics:
            have = out.get(t.name)
            if have is None or (t.count > have.count and not t.problem):
                out[t.name] = t
    return dict(sorted(out.items()))


def _is_finger(joint: str) -> bool:
    return "finger" in joint.lower()


def _identifier(text: str, taken: set[str]) -> str:
    name = re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_") or "camera"
    if not name[0].isalpha():
        name = f"cam_{name}"
    unique, i = name, 2
    while unique in taken:
        unique, i = f"{name}_{i}", i + 1
    taken.add(unique)
    return unique


def view_name(topic: str) -> str:
    """A view name from an image topic: its specific parts (``/camera_left/color/image_raw`` -> ``camera_left``)."""
    parts = [p for p in topic.strip("/").split("/") if p]
    specific = [p for p in parts if p.lower() not in _GENERIC_PARTS]
    return "_".join(specific) if specific else (parts[0] if parts else "camera")


def _image_base(topic: str) -> str:
    for suffix in ("/compressed", "/theora", "/compressedDepth"):
        if topic.endswith(suffix):
            return topic[: -len(suffix)]
    return topic


def _tolerance(t: TopicReport, default: float) -> float:
    """The default, or 1.5 inter-arrivals for slower streams (from the median, so gaps do not widen it)."""
    if t.median_dt_s is None:
        return default
    return round(max(default, 1.5 * t.median_dt_s), 3)


def _stamp(t: TopicReport) -> str:
    if t.time_base == "header" and not any("clock" in n for n in t.notes):
        return "header"
    return "log"


def _camera_info_for(image_topic: str, infos: list[str]) -> str | None:
    best, best_len = None, -1
    for info in infos:
        ns = info.rsplit("/", 1)[0]
        if ns and (image_topic == ns or image_topic.startswith(ns + "/")) and len(ns) > best_len:
            best, best_len = info, len(ns)
    return best


def scaffold_config(reports: InspectReport | Sequence[InspectReport]) -> dict[str, Any]:
    """A draft rig config from what the recordings hold; what they cannot tell is ``"FILL ME: ..."``."""
    if isinstance(reports, InspectReport):
        reports = [reports]
    topics = _merged_topics(list(reports))
    usable = {n: t for n, t in topics.items() if t.count and not t.problem}

    # -- images: cameras and tactile sensors (one entry per image, raw preferred over its compressed copy)
    images = [t for t in usable.values() if t.msgtype in (IMAGE, COMPRESSED) and "depth" not in t.name.lower()]
    by_base: dict[str, TopicReport] = {}
    for t in sorted(images, key=lambda t: (t.msgtype != IMAGE, t.name)):
        by_base.setdefault(_image_base(t.name), t)
    info_topics = [n for n, t in usable.items() if t.msgtype == CAMERA_INFO]
    taken: set[str] = set()
    cameras, tactile = [], []
    for base, t in sorted(by_base.items()):
        common = {"topic": t.name, "type": t.msgtype, "stamp": _stamp(t), "policy": "nearest"}
        if any(w in t.name.lower() for w in TACTILE_WORDS):
            name = _identifier(view_name(base), taken)
            w, h = t.details.get("width"), t.details.get("height")
            tactile.append({
                "name": name,
                **common,
                "tolerance_s": _tolerance(t, 0.05),
                "link": _fill(f"URDF link (finger) this sensor is fixed to, e.g. panda_{'right' if 'right' in name.lower() else 'left'}finger"),
                "T_link_sensor": {
                    "translation": _fill("[x, y, z] in m of the gel centre (on its surface) in the link"),
                    "rotation": _fill("[qx, qy, qz, qw] of the gel frame in the link; z = outward normal"),
                },
                "image": {"width": w, "height": h} if w and h else {"width": _fill("px"), "height": _fill("px")},
                "m_per_px": _fill("gel pixel pitch in m per px (GelSight Mini: about 5.8e-5)"),
                "axes": {"u": "+x", "v": "-y"},
                "grid": {"rows": 6, "cols": 8},
            })
            continue
        name = _identifier(view_name(base), taken)
        info = _camera_info_for(t.name, info_topics)
        intrinsics = (
            {"camera_info_topic": info}
            if info
            else {"file": _fill("camera_info YAML of this camera (or inline width/height/fx/fy/cx/cy)")}
        )
        cameras.append({
            "name": name,
            **common,
            "tolerance_s": _tolerance(t, 0.05),
            "intrinsics": intrinsics,
            "mount": {
                "parent": _fill("URDF link the camera is fixed to (the base for a fixed camera, the hand for a wrist camera)"),
                "translation": _fill("[x, y, z] in m of the optical frame in the parent (T_parent_camera)"),
                "rotation": _fill("[qx, qy, qz, qw] of the optical frame (z forward, x right, y down)"),
            },
        })

    # -- joint states: the arm (most non-finger joints) and the fingers (gripper width)
    joint_topics = [t for t in usable.values() if t.msgtype == JOINT_STATE and t.details.get("names")]
    arm_topic = max(
        joint_topics,
        key=lambda t: (sum(not _is_finger(j) for j in t.details["names"]), t.count),
        default=None,
    )
    if arm_topic is not None and not any(not _is_finger(j) for j in arm_topic.details["names"]):
        arm_topic = None
    arm_joints = [j for j in arm_topic.details["names"] if not _is_finger(j)] if arm_topic else []
    finger_topic = None
    finger_joints: list[str] = []
    candidates = sorted(joint_topics, key=lambda t: (t is arm_topic, t.name))  # a gripper's own topic first
    for t in candidates:
        fingers = [j for j in t.details["names"] if _is_finger(j)]
        if fingers:
            finger_topic, finger_joints = t, fingers
            break
    franka = next((t for t in usable.values() if t.msgtype == FRANKA_STATE), None)

    robot: dict[str, Any] = {
        "urdf": _fill("path to the robot's URDF, with the tactile fingers (and the wrist camera link)"),
        "base_frame": _fill("URDF link that is the dataset's world frame" + (", e.g. panda_link0" if any("panda" in j for j in arm_joints) else "")),
        "arm_joints": arm_joints or _fill("arm joint names in the order of the exported state, as in the URDF"),
    }
    if finger_joints:
        robot["finger_joint"] = finger_joints[0]
        robot["finger_joint_per_width"] = 0.5
    if arm_topic is not None:
        joint_state: dict[str, Any] = {
            "topic": arm_topic.name, "type": JOINT_STATE, "field": "position", "stamp": _stamp(arm_topic),
            "policy": "interpolate", "tolerance_s": _tolerance(arm_topic, 0.05),
        }
    elif franka is not None:
        joint_state = {
            "topic": franka.name, "type": FRANKA_STATE, "field": "q", "stamp": _stamp(franka),
            "policy": "interpolate", "tolerance_s": _tolerance(franka, 0.05),
        }
    else:
        joint_state = {"topic": _fill("topic of the arm joint positions"), "type": JOINT_STATE, "field": "position"}

    # -- gripper: width from the finger joints, command from a Float64/Bool topic named for the gripper
    gripper: dict[str, Any] = {}
    if finger_topic is not None:
        width: dict[str, Any] = {"topic": finger_topic.name, "type": JOINT_STATE, "field": "position"}
        if any(not _is_finger(j) for j in finger_topic.details["names"]):
            width["names"] = finger_joints
        width.update(reduce="sum" if len(finger_joints) > 1 else "first", stamp=_stamp(finger_topic),
                     policy="corners", tolerance_s=_tolerance(finger_topic, 0.1))
        if len(finger_joints) == 1:
            width["scale"] = 2.0  # one finger's travel is half the opening
        gripper["width"] = width
    command_topic = next(
        (t for t in usable.values() if t.msgtype in SCALAR_COMMANDS and "gripper" in t.name.lower()), None
    )
    if command_topic is not None:
        gripper["command"] = {
            "topic": command_topic.name, "type": command_topic.msgtype, "field": "data", "stamp": "log",
            "policy": "hold", "tolerance_s": 1.0,
        }
        gripper["grasped"] = {"source": "command", "threshold": 0.5, "when": "above"}
    elif "width" in gripper:
        gripper["grasped"] = {"source": "width", "threshold": _fill("width in m below which the fingers hold the object"), "when": "below"}
    else:
        gripper["grasped"] = {"source": _fill("command | width | force, and give that stream under gripper"), "threshold": _fill("number")}
    gripper["settle_s"] = 0.3

    if command_topic is not None:
        action_gripper = "command"
    elif "width" in gripper:
        action_gripper = "width_threshold"
    else:
        action_gripper = "none"

    tasks_in_metadata = any("task" in r.metadata for r in reports)
    task: dict[str, Any] = (
        {"source": "metadata", "metadata_key": "task"}
        if tasks_in_metadata
        else {"source": "filename", "pattern": _fill("regex with (?P<task>...) matching the recording names, e.g. '^(?P<task>[a-z]+)_'")}
    )
    rates = [t.rate_hz for t in usable.values() if t.msgtype in (IMAGE, COMPRESSED) and t.rate_hz]
    fps = 10 if not rates or min(rates) >= 10 else max(1, int(math.floor(min(rates))))

    config: dict[str, Any] = {"version": 1, "fps": fps, "robot": robot, "joint_state": joint_state, "gripper": gripper}
    config["cameras"] = cameras or [{
        "name": _fill("view name"), "topic": _fill("image topic"), "type": IMAGE,
        "intrinsics": {"file": _fill("camera_info YAML")},
        "mount": {"parent": _fill("URDF link"), "translation": _fill("[x, y, z]"), "rotation": _fill("[qx, qy, qz, qw]")},
    }]
    config["tactile"] = tactile or [{
        "name": _fill("sensor name"), "topic": _fill("tactile image topic"), "type": IMAGE,
        "link": _fill("finger link"), "T_link_sensor": {"translation": _fill("[x, y, z]"), "rotation": _fill("[qx, qy, qz, qw]")},
        "image": {"width": _fill("px"), "height": _fill("px")}, "m_per_px": _fill("m per px"),
    }]
    config["action"] = {"joints": "delta_next", "gripper": action_gripper}
    config["sync"] = {"stale_policy": "drop"}
    config["task"] = task
    config["annotation"] = {"drawn_length_m": 0.012, "percentile": 95, "clip_factor": 2.0}
    undefined = sorted({t.msgtype for t in topics.values() if t.problem and "msg_paths" in t.problem})
    if undefined:
        config["msg_paths"] = [_fill(f"folder holding <pkg>/msg/<Type>.msg for {', '.join(undefined)}")]
    return config


def scaffold_blanks(config: Any, path: str = "") -> list[str]:
    """Places (``cameras[0].mount.parent``) of the ``FILL ME`` values left in a config."""
    out: list[str] = []
    if isinstance(config, dict):
        for k, v in config.items():
            out += scaffold_blanks(v, f"{path}.{k}" if path else str(k))
    elif isinstance(config, list):
        for i, v in enumerate(config):
            out += scaffold_blanks(v, f"{path}[{i}]")
    elif isinstance(config, str) and config.startswith(FILL):
        out.append(path)
    return out


class _Dumper(yaml.SafeDumper):
    """Block style, but short lists of plain values on one line (``[0.0, 0.0, 0.045]``)."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flow = all(isinstance(v, (int, float, str, bool)) and len(str(v)) < 40 for v in data) and len(data) <= 10
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def write_scaffold(path: Path, config: Mapping[str, Any], reports: Iterable[InspectReport] = ()) -> Path:
    """Write the draft config as YAML with a header comment (which recordings, what to fill in)."""
    path = Path(path)
    blanks = scaffold_blanks(dict(config))
    lines = [
        "# Draft rig config written by `tapvla inspect`.",
        f"# Replace every value starting with '{FILL}' ({len(blanks)} left), check the rest, then use it",
        "# with `tapvla ingest -c`. The structure is schemas/rig.schema.json; examples/paper_rig.yaml is a",
        "# complete example. Tolerances were set from the recorded median inter-arrival times.",
    ]
    reports = list(reports)
    if reports:
        lines.append("# From:")
        lines += [f"#   {r.path} ({r.kind}, {r.duration_s or 0:.1f} s)" for r in reports]
        notes = list(dict.fromkeys(n for r in reports for n in r.notes))
        if notes:
            lines.append("# Notes:")
            lines += [f"#   {n}" for n in notes]
    text = "\n".join(lines) + "\n" + yaml.dump(dict(config), Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=120)
    tmp = path.with_name(f".{path.name}.partial")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write the config scaffold {path}: {exc}") from None
    return path

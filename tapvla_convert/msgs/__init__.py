"""Message definitions the stock rosbags type stores lack, shipped as ``.msg`` files.

``msg_dir()`` holds ``<package>/msg/<Type>.msg``; ``register_custom_types`` adds them to a
rosbags typestore under the normalised name (``franka_msgs/msg/FrankaState``), which is
also the name rosbags uses for ROS 1 types.
"""

from __future__ import annotations

from pathlib import Path

from rosbags.typesys import get_types_from_msg
from rosbags.typesys.store import Typestore

from tapvla_convert.errors import RecordingError

_DIR = Path(__file__).resolve().parent


def msg_dir() -> Path:
    """The folder of shipped ``<package>/msg/<Type>.msg`` files."""
    return _DIR


def custom_msg_texts() -> dict[str, str]:
    """Shipped definitions by normalised type name, e.g. ``{'franka_msgs/msg/FrankaState': text}``."""
    texts: dict[str, str] = {}
    for path in sorted(_DIR.glob("*/msg/*.msg")):
        texts[f"{path.parent.parent.name}/msg/{path.stem}"] = path.read_text(encoding="utf-8")
    return texts


def register_custom_types(typestore: Typestore) -> Typestore:
    """Add the shipped types to ``typestore`` (in place) and return it.

    A type the store already knows is left alone: the stock definition (e.g. ROS 2's
    tf2_msgs) is the real one, and rosbags cannot replace a registered type anyway.
    """
    types = {}
    for name, text in custom_msg_texts().items():
        if name in typestore.fielddefs:
            continue
        try:
            types.update(get_types_from_msg(text, name))
        except Exception as exc:  # rosbags raises several parser error types
            raise RecordingError(f"shipped message definition {name} cannot be parsed: {exc}") from exc
    if types:
        typestore.register(types)
    return typestore

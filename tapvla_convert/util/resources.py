"""Locate the files shipped beside the code: schemas/, calibration/, examples/.

In a wheel they live in ``tapvla_convert/_data``; in a source checkout (editable
install, tests) they are the top-level folders of the repository.
"""

from __future__ import annotations

from pathlib import Path

from tapvla_convert.errors import ConfigError

_PKG = Path(__file__).resolve().parent.parent  # the tapvla_convert package (this is util/)
_KINDS = ("schemas", "calibration", "examples")

#: Prefix that names a file shipped with the package, e.g. ``pkg:calibration/franka_panda_gelsight.urdf``.
PKG_PREFIX = "pkg:"


def data_dir(kind: str) -> Path:
    """The folder of shipped files of one kind (``schemas``, ``calibration``, ``examples``)."""
    if kind not in _KINDS:
        raise ValueError(f"unknown resource kind {kind!r}")
    for root in (_PKG / "_data", _PKG.parent):
        candidate = root / kind
        if candidate.is_dir():
            return candidate
    raise ConfigError(f"the shipped folder '{kind}/' is missing from the installation at {_PKG}; reinstall tapvla-convert")


def resolve_path(value: str, base: Path | None) -> Path:
    """A path from a config: ``pkg:<kind>/<file>`` names a shipped file, a relative path is taken from ``base``."""
    if value.startswith(PKG_PREFIX):
        rel = Path(value[len(PKG_PREFIX):])
        kind, rest = rel.parts[0], Path(*rel.parts[1:])
        return data_dir(kind) / rest
    path = Path(value).expanduser()
    if not path.is_absolute() and base is not None:
        path = base / path
    return path

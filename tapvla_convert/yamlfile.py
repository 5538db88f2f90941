"""Reading a YAML file the user wrote: safe_load only, and every failure as a clear error."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .errors import TapvlaError


def read_yaml(path: Path, what: str, error: type[TapvlaError]) -> Any:
    """The parsed content of ``path`` (a ``what``, e.g. "rig config"); problems raise ``error``
    naming the file, and for syntax errors the line and column."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder; give the {what}'s YAML file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read the {what}: {exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise error(f"{path}: invalid YAML{at}: {getattr(exc, 'problem', None) or exc}") from None

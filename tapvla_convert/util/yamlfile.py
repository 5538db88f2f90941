"""Reading a YAML file the user wrote: safe_load only, and every failure as a clear error."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from tapvla_convert.errors import TapvlaError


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
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise error(f"{path}: invalid YAML{at}: {getattr(exc, 'problem', None) or exc}") from None
    except RecursionError:
        raise error(f"{path}: invalid YAML: nested more than Python can parse; a {what} is a few levels deep") from None
    _check_tree(data, path, what, error)
    return data


_MAX_DEPTH = 64  # far deeper than any config; the checks after loading recurse
_MAX_NODES = 200_000  # aliases can make a small file a huge tree ("billion laughs")


def _check_tree(data: Any, path: Path, what: str, error: type[TapvlaError]) -> None:
    """Refuse a document that refers to itself (``&a [*a]``), nests deeper than :data:`_MAX_DEPTH` or
    expands (through aliases) to more than :data:`_MAX_NODES` values."""
    stack: list[tuple[Any, int, frozenset[int]]] = [(data, 0, frozenset())]
    seen = 0
    while stack:
        node, depth, above = stack.pop()
        seen += 1
        if seen > _MAX_NODES:
            raise error(f"{path}: invalid YAML: its aliases (*name) expand to more than {_MAX_NODES:,} values; "
                        f"a {what} is far smaller")
        if not isinstance(node, (dict, list)):
            continue
        if id(node) in above:
            raise error(f"{path}: invalid YAML: an alias (*name) refers to a node that contains it; a {what} cannot be recursive")
        if depth > _MAX_DEPTH:
            raise error(f"{path}: invalid YAML: nested more than {_MAX_DEPTH} levels deep; a {what} is a few levels deep")
        children = list(node.keys()) + list(node.values()) if isinstance(node, dict) else node
        inner = above | {id(node)}
        stack.extend((child, depth + 1, inner) for child in children)

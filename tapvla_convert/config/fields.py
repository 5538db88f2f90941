"""The schema as the one source of every config field: reading ``schemas/rig.schema.json``,
declaring a dataclass field by its place there (:func:`schema_field`), and building a dataclass
from a config section by those places (:func:`build`).

A place is a ``$defs`` name (or :data:`ROOT`) and the keys below it: ``("flow", "winsize")`` is
``$defs.flow.properties.winsize``, ``("tactile", "grid", "rows")`` the ``rows`` of a tactile
sensor's ``grid``. Its last keys are also where the value sits in the config section the
dataclass is built from, so the field's name, default and reading are written once.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import jsonschema

from tapvla_convert.util.resources import data_dir

SCHEMA_FILE = "rig.schema.json"

#: The first part of a place at the schema's top level (``fps``, ``msg_paths``, ...), not in ``$defs``.
ROOT = "#"

#: The key of a field's :class:`SchemaPlace` in its ``dataclasses.Field.metadata``.
SCHEMA = "schema"

T = TypeVar("T")


@functools.cache
def rig_schema() -> dict[str, Any]:
    """The rig config's JSON Schema (``schemas/rig.schema.json``)."""
    path = data_dir("schemas") / SCHEMA_FILE
    schema = json.loads(path.read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return schema


def schema_def(name: str) -> dict[str, Any]:
    """``$defs.<name>``, or the schema itself for :data:`ROOT`."""
    return rig_schema() if name == ROOT else rig_schema()["$defs"][name]


def ref_name(node: Mapping[str, Any]) -> str | None:
    """The ``$defs`` name a node refers to (``{"$ref": "#/$defs/flow"}`` -> ``flow``)."""
    ref = node.get("$ref")
    return ref.rsplit("/", 1)[-1] if isinstance(ref, str) else None


def resolved(node: Mapping[str, Any]) -> dict[str, Any]:
    """A node with its ``$ref`` target merged in; the node's own keywords (description, default) win."""
    name = ref_name(node)
    own = {k: v for k, v in node.items() if k != "$ref"}
    return {**resolved(schema_def(name)), **own} if name is not None else own


def is_section(node: Mapping[str, Any]) -> bool:
    """An object with its own keys (``sync``, ``grid``): its default ``{}`` means "its keys' defaults"."""
    return "properties" in resolved(node)


def default_of(node: Mapping[str, Any]) -> Any:
    """A node's default, its own or its ``$ref`` target's; :data:`dataclasses.MISSING` when it has none."""
    whole = resolved(node)
    return copy.deepcopy(whole["default"]) if "default" in whole else dataclasses.MISSING


def filled(section: Mapping[str, Any] | None, node: str | Mapping[str, Any]) -> dict[str, Any]:
    """``section`` with the defaults of its schema ``node`` (a ``$defs`` name or a subschema) filled in.

    The schema is the one source of defaults; the code holds only those that depend on context.
    """
    props = resolved(schema_def(node) if isinstance(node, str) else node).get("properties", {})
    defaults = {k: d for k, v in props.items() if (d := default_of(v)) is not dataclasses.MISSING}
    return {**defaults, **(section or {})}


@dataclasses.dataclass(frozen=True)
class SchemaPlace:
    """Where a dataclass field is defined in the schema.

    ``rule`` names the code (``module.NAME``) that holds the field's default where it depends on
    context (a gripper stream's policy by its role, ``flow.scale`` by the method, ...): the schema
    describes such a default but cannot hold it.
    """

    path: tuple[str, ...]
    rule: str | None = None

    @property
    def key(self) -> tuple[str, ...]:
        """Where the value sits in the section the dataclass is built from (``()``: the section itself)."""
        return self.path[1:]

    def node(self) -> dict[str, Any]:
        """The schema node at this place (a ``$ref`` at the end is left as it is)."""
        node: Mapping[str, Any] = schema_def(self.path[0])
        for key in self.key:
            node = resolved(node)["properties"][key]
        return dict(node)

    def object_def(self) -> str:
        """The ``$defs`` name of the object at this place, for a nested dataclass built from it."""
        node = self.node()
        items = node.get("items")
        name = ref_name(items if isinstance(items, Mapping) else node)
        if name is None and not self.key:
            name = self.path[0]
        if name is None:
            raise TypeError(f"{self}: a nested dataclass needs a place that is a $defs object")
        return name

    def __str__(self) -> str:
        head = "" if self.path[0] == ROOT else f"$defs.{self.path[0]}"
        return ".".join([head] + [f"properties.{k}" for k in self.key]).lstrip(".") or "(the schema)"


def schema_field(
    *path: str,
    rule: str | None = None,
    required: bool = False,
    default: Any = dataclasses.MISSING,
    default_factory: Any = dataclasses.MISSING,
    **kwargs: Any,
) -> Any:
    """A dataclass field defined by the schema at ``path``; its default is the schema's.

    Where the schema has no default, ``default`` / ``default_factory`` say what an absent key is
    (``None``, an empty section); giving one where the schema has a default is refused, so a
    default is never written twice. ``required`` keeps a field without a default although the
    schema has one (a dataclass only the loader builds, its field order fixed). The schema default
    is converted as the schema types it (number -> float, array -> tuple, object -> read-only
    mapping); the tests check that each field's annotation agrees with that type.
    """
    place = SchemaPlace(tuple(path), rule)
    try:
        node = place.node()
    except KeyError:
        raise TypeError(f"schema_field{path}: no such place in {SCHEMA_FILE}") from None
    metadata = {**kwargs.pop("metadata", {}), SCHEMA: place}
    value = dataclasses.MISSING if is_section(node) else default_of(node)
    if value is not dataclasses.MISSING:
        if default is not dataclasses.MISSING or default_factory is not dataclasses.MISSING:
            raise TypeError(f"{place}: the schema holds this field's default ({value!r}); do not repeat it")
        if required:
            return dataclasses.field(metadata=metadata, **kwargs)
        value = _as_schema_types(value, resolved(node))
        if isinstance(value, Mapping):  # a fresh read-only mapping each, as a dict default cannot be shared
            return dataclasses.field(default_factory=lambda: types.MappingProxyType(dict(value)), metadata=metadata, **kwargs)
        return dataclasses.field(default=value, metadata=metadata, **kwargs)
    return dataclasses.field(default=default, default_factory=default_factory, metadata=metadata, **kwargs)


def schema_place(f: dataclasses.Field[Any]) -> SchemaPlace | None:
    """The schema place a dataclass field was declared with, if it was."""
    place = f.metadata.get(SCHEMA)
    return place if isinstance(place, SchemaPlace) else None


def _as_schema_types(value: Any, node: Mapping[str, Any]) -> Any:
    """A JSON default as the dataclasses hold it: numbers by the schema type, lists as tuples."""
    kind = node.get("type")
    if kind == "number":
        return float(value)
    if kind == "integer":
        return int(value)
    if isinstance(value, list):
        items = node.get("items")
        return tuple(_as_schema_types(v, resolved(items) if isinstance(items, Mapping) else {}) for v in value)
    return value


# --------------------------------------------------------------------------- building


class _Absent:
    """A key absent from the config whose schema has no default: the dataclass default applies."""


_ABSENT = _Absent()


def build(cls: type[T], section: Mapping[str, Any] | None, node: str, **given: object) -> T:
    """``cls`` from a config ``section`` that the schema object ``node`` (a ``$defs`` name or :data:`ROOT`) describes.

    Each field declared with :func:`schema_field` is read at its key in ``section``, the schema's
    defaults filled in at every level, and converted to the field's annotated type; a nested
    dataclass is built the same way from its own section. ``given`` are the fields the caller
    works out (calibration files read, paths resolved); a key absent without a schema default
    leaves the dataclass default. Runs on a schema-valid config only.
    """
    hints = _hints(cls)
    values: dict[str, object] = dict(given)
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        place = schema_place(f)
        if place is None or f.name in values:
            continue
        value = _value_at(section or {}, schema_def(node), place.key)
        if value is not _ABSENT:
            values[f.name] = _convert(hints[f.name], value, place)
    return cls(**values)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _value_at(section: Mapping[str, Any], node: Mapping[str, Any], key: tuple[str, ...]) -> Any:
    """The value at ``key`` below ``section``: the config's, else the schema default; an absent
    object on the way counts as empty (its keys' defaults apply)."""
    value: Any = section
    for i, k in enumerate(key):
        props = resolved(node).get("properties", {})
        if k not in props:  # a key this object does not have (a camera stream has no 'reduce')
            return _ABSENT
        node = props[k]
        if isinstance(value, Mapping) and k in value:
            value = value[k]
        elif (d := default_of(node)) is not dataclasses.MISSING:
            value = d
        elif i < len(key) - 1 and is_section(node):
            value = {}
        else:
            return _ABSENT
    return value


def _convert(hint: Any, value: Any, place: SchemaPlace) -> Any:
    """A schema-valid config value as the annotated type ``hint`` holds it."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, place)
    if hint is float or hint is int:
        return hint(value)
    if hint is str:
        return value
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, place) for v in value)
        return tuple(_convert(a, v, place) for a, v in zip(args, value, strict=True))
    if origin is Mapping:
        return types.MappingProxyType({k: _convert(args[1], v, place) for k, v in value.items()})
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return build(hint, value, place.object_def())
    if hint is Path:
        raise TypeError(f"{place}: a path is resolved against the config's folder; give it to build()")
    raise TypeError(f"{place}: no conversion to {hint!r}")

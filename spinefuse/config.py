"""What every configuration dataclass and record of spinefuse shares.

Every tunable lives in a frozen dataclass with defaults. Configs with named presets expose them the same
way: a ``PRESETS`` class variable listing the names and a ``Cls.preset(name, ...)`` classmethod that
refuses an unknown name with `ConfigError` (through `checks.check_option`).

One serialisation serves every config and record: `record_dict`. A dataclass gets it as ``to_dict()`` by
inheriting `Config`, and declares on the class where its record differs from its fields (``DICT_OMIT``,
``DICT_OMIT_DEFAULT``, ``DICT_RENAME``, ``DICT_EXTRA``, ``DICT_LISTS``); a named tuple is passed to
`record_dict` (or `plain`) directly. A class keeps a ``to_dict`` of its own only where its record is
shaped otherwise."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np


def _is_named_tuple(value: Any) -> bool:
    return isinstance(value, tuple) and hasattr(type(value), "_fields")


def plain(value: Any) -> Any:
    """`value` with records as their ``to_dict()`` (dataclasses and named tuples without one: `record_dict`),
    mappings as dicts, arrays as lists and paths as strings; other tuples stay tuples (as
    `dataclasses.asdict` leaves them)."""
    if (dataclasses.is_dataclass(value) and not isinstance(value, type)) or _is_named_tuple(value):
        to_dict = getattr(value, "to_dict", None)
        return to_dict() if callable(to_dict) else record_dict(value)
    if isinstance(value, tuple):
        return tuple(plain(v) for v in value)
    if isinstance(value, list):
        return [plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return value


def _listed(value: Any) -> Any:
    """`value` (from `plain`) with its tuples, at every depth, as lists: the shape JSON reads back."""
    if isinstance(value, tuple | list):
        return [_listed(v) for v in value]
    if isinstance(value, dict):
        return {k: _listed(v) for k, v in value.items()}
    return value


def record_dict(record: Any) -> dict[str, Any]:
    """A dataclass or named tuple as a dict: its fields in order (each through `plain`), less the class's
    ``DICT_OMIT`` (and its ``DICT_OMIT_DEFAULT`` fields where they hold their default), each under its
    ``DICT_RENAME`` key, then its ``DICT_EXTRA`` attributes (a method is called); tuples as lists at every
    depth where ``DICT_LISTS``. Without these class variables: every field by name."""
    cls = type(record)
    if dataclasses.is_dataclass(record) and not isinstance(record, type):
        names = [f.name for f in dataclasses.fields(record)]
    elif _is_named_tuple(record):
        names = list(record._fields)
    else:
        raise TypeError(f"{cls.__name__} is neither a dataclass nor a named tuple")
    omit = set(getattr(cls, "DICT_OMIT", ()))
    if defaults := getattr(cls, "DICT_OMIT_DEFAULT", ()):
        declared = {f.name: f.default for f in dataclasses.fields(record)}
        omit |= {n for n in defaults if getattr(record, n) == declared[n]}
    rename: Mapping[str, str] = getattr(cls, "DICT_RENAME", {})
    doc = {rename.get(n, n): plain(getattr(record, n)) for n in names if n not in omit}
    for name in getattr(cls, "DICT_EXTRA", ()):
        value = getattr(record, name)
        doc[name] = plain(value() if callable(value) else value)
    return _listed(doc) if getattr(cls, "DICT_LISTS", False) else doc


class Config:
    """Base of the config and record dataclasses: ``to_dict()`` by `record_dict`, shaped by the class
    variables below."""

    DICT_OMIT: ClassVar[tuple[str, ...]] = ()
    """Fields left out of ``to_dict()``."""
    DICT_OMIT_DEFAULT: ClassVar[tuple[str, ...]] = ()
    """Fields (dataclasses only) written only where they differ from their default: a field added later
    leaves the records, and the hashes of records, made before it as they were."""
    DICT_RENAME: ClassVar[Mapping[str, str]] = {}
    """Field name → the key it is written under (in the field's place)."""
    DICT_EXTRA: ClassVar[tuple[str, ...]] = ()
    """Derived attributes (properties, or methods taking no argument) written after the fields."""
    DICT_LISTS: ClassVar[bool] = False
    """Whether tuples are written as lists, at every depth (the record as JSON reads it back)."""

    def to_dict(self) -> dict[str, Any]:
        """Every field by name, nested configs as their ``to_dict()`` (JSON-ready but for tuples, unless
        ``DICT_LISTS``), shaped by the class variables."""
        return record_dict(self)

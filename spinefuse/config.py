"""What every configuration dataclass of spinefuse shares.

Every tunable lives in a frozen dataclass with defaults. Configs with named presets expose them the same
way: a ``PRESETS`` class variable listing the names and a ``Cls.preset(name, ...)`` classmethod that
refuses an unknown name with `ConfigError` (through `checks.check_option`). Every config has
``to_dict()``; `Config` gives one to the configs that need nothing special."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np


def plain(value: Any) -> Any:
    """`value` with nested configs as their ``to_dict()``, other dataclasses as dicts, arrays as lists and
    paths as strings; tuples stay tuples (as `dataclasses.asdict` leaves them)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        to_dict = getattr(value, "to_dict", None)
        if callable(to_dict):
            return to_dict()
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return tuple(plain(v) for v in value)
    if isinstance(value, list):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return value


class Config:
    """Base of the config dataclasses: ``to_dict()``, every field by name (see `plain`)."""

    def to_dict(self) -> dict[str, Any]:
        """Every field by name, nested configs as their ``to_dict()`` (JSON-ready but for tuples)."""
        if not dataclasses.is_dataclass(self):
            raise TypeError(f"{type(self).__name__} is not a dataclass")
        return {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

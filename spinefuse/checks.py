"""Checks of option values, one message style: ``unknown <what> 'value' (one of a, b, c)``.

Library functions check what they are given with these, so a bad value reaches the user as a
`ConfigError` with the same wording whichever command or function it went through."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TypeVar

from .errors import ConfigError

T = TypeVar("T")


def check_option(what: str, value: object, allowed: Iterable[T]) -> T:
    """`value` when it is one of `allowed`; else `ConfigError`: "unknown WHAT 'value' (one of ...)"."""
    choices = list(allowed)
    for choice in choices:
        if value == choice:
            return choice
    raise ConfigError(unknown_message(what, value, choices))


def unknown_message(what: str, value: object, choices: Iterable[object]) -> str:
    """The message of `check_option`: "unknown WHAT 'value' (one of a, b, c)"."""
    return f"unknown {what} {value!r} (one of {', '.join(str(c) for c in choices)})"


def check_options(what: str, values: Iterable[object], allowed: Sequence[T]) -> list[T]:
    """Every one of `values` checked by `check_option` (in their order)."""
    return [check_option(what, v, allowed) for v in values]


def check_at_least(what: str, value: int, low: int) -> int:
    """`value` when it is at least `low`; else `ConfigError`: "WHAT must be at least LOW"."""
    if not value >= low:
        raise ConfigError(f"{what} must be at least {low}")
    return value


def check_range(
    what: str,
    value: float,
    low: float,
    high: float,
    *,
    unit: str = "",
    integer: bool = False,
    range_name: str = "",
) -> float:
    """`value` when `low <= value <= high` (and finite); else `ConfigError`:
    "WHAT 80 is outside LOW-HIGH UNIT", or with a `range_name` "WHAT 80 is outside RANGE_NAME LOW-HIGH UNIT"
    (e.g. "the simulator's range")."""
    ok = isinstance(value, int | float) and low <= value <= high
    if ok and integer and not float(value).is_integer():
        ok = False
    if not ok:
        suffix = f" {unit}" if unit else ""
        named = f"{range_name} " if range_name else ""
        shown = f"{value:g}" if isinstance(value, int | float) else repr(value)
        raise ConfigError(f"{what} {shown} is outside {named}{low:g}-{high:g}{suffix}")
    return value


def parse_frame_size(text: str, low: int = 16, high: int = 4096) -> tuple[int, int]:
    """'800x600' → (800, 600) [px]; `ConfigError` when it is not WIDTHxHEIGHT or a side is outside
    `low`..`high` px."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"frame size must look like 800x600, not {text!r}") from None
    if not (low <= width <= high and low <= height <= high):
        raise ConfigError(f"frame size {width}x{height} is outside {low}..{high} px")
    return width, height

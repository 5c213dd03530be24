"""`FigureResult`: one figure or table of the paper, what it plots and its caption."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass
class FigureResult:
    """A figure (`figure` set) or a table (`tables`: file suffix → content, e.g. {'md': ..., 'csv': ...}).

    `data` holds the plotted arrays / tabulated values (what tests check). A result with `missing` set was
    skipped: its inputs were not there, and `missing` says which."""

    name: str
    caption: str
    figure: Figure | None = None
    data: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, str] = field(default_factory=dict)
    simulated: bool = False
    missing: str | None = None

    @property
    def skipped(self) -> bool:
        return self.missing is not None


def skipped(name: str, caption: str, missing: str) -> FigureResult:
    """The placeholder of a figure whose inputs are missing."""
    return FigureResult(name, caption, missing=missing)


def sim_prefix(simulated: bool) -> str:
    return "SIMULATED data. " if simulated else ""

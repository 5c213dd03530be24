"""`FigureResult`: one figure or table of the paper, what it plots and its caption."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from ..notice import simulated_caption

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass
class FigureResult:
    """A figure (`figure` set) or a table (`tables`: file suffix → content, e.g. {'md': ..., 'csv': ...}).

    `data` holds the plotted arrays / tabulated values (what tests check). A result with `missing` set was
    skipped: `missing` names the input it lacked and `why` says what was wrong with it when it was there
    but unusable (corrupt, or without the section needed); `reason` is the sentence to show."""

    name: str
    caption: str
    figure: Figure | None = None
    data: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, str] = field(default_factory=dict)
    simulated: bool = False
    missing: str | None = None
    why: str | None = None
    body_md: str = ""
    """A table's Markdown without its caption (what the index shows); `tables['md']` is the caption, a
    blank line and this."""

    @property
    def skipped(self) -> bool:
        return self.missing is not None

    @property
    def reason(self) -> str:
        """Why the result was skipped: 'missing PATH', or what was wrong with the input that was there."""
        return self.why or f"missing {self.missing}"


def skipped(name: str, caption: str, missing: str, why: str | None = None) -> FigureResult:
    """The placeholder of a figure whose input `missing` is absent (`why` None) or unusable (`why` says
    how)."""
    return FigureResult(name, caption, missing=missing, why=why)


def sim_prefix(simulated: bool) -> str:
    """'SIMULATED data. ' before a simulated result's caption (`notice.simulated_caption`)."""
    return simulated_caption(simulated)

"""One look for every paper figure: fonts, sizes, level / signal / method / set-point colours, the SIMULATED
mark. Figures are `matplotlib.figure.Figure` objects on the Agg canvas (no pyplot, backend untouched)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..notice import SIMULATED
from ..report.colours import LEVEL_COLOURS, SIGNAL_COLOURS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "LEVEL_COLOURS",
    "METHOD_COLOURS",
    "RC",
    "SETPOINT_COLOURS",
    "SIGNAL_COLOURS",
    "SIMULATED",
    "mark_simulated",
    "new_figure",
]

METHOD_COLOURS: dict[str, str] = {
    "force": SIGNAL_COLOURS["force"],
    "us": SIGNAL_COLOURS["us"],
    "fusion": "#2e7d32",
}
SETPOINT_COLOURS: dict[float, str] = {2.0: "#1b9e77", 10.0: "#1f4e79", 15.0: "#c0392b"}
RC: Any = {
    "font.family": "DejaVu Sans",
    "font.size": 8.0,
    "axes.titlesize": 9.0,
    "axes.labelsize": 8.0,
    "legend.fontsize": 7.0,
    "xtick.labelsize": 7.0,
    "ytick.labelsize": 7.0,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "lines.linewidth": 1.0,
    "svg.hashsalt": "spinefuse",
    "pdf.fonttype": 42,
}
"""matplotlib settings applied while a figure is built (`new_figure`) and saved (`write_figures`)."""


def new_figure(width_in: float = 7.0, height_in: float = 4.0) -> Figure:
    """A Figure on the Agg canvas with the style's settings."""
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    with mpl.rc_context(RC):
        fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def mark_simulated(fig: Figure, simulated: bool) -> None:
    """Stamp 'SIMULATED data' in the figure's top-right corner when the data is simulated."""
    if simulated:
        fig.text(0.995, 0.995, f"{SIMULATED} data", ha="right", va="top", fontsize=7, color="#b00020")


def setpoint_colour(setpoint_n: float) -> str:
    return SETPOINT_COLOURS.get(float(setpoint_n), "#555555")

"""The paper's tables and figures, regenerated from a results folder (see `collect`).

Each figure module has functions `figure_xxx(inputs) -> FigureResult` (name, caption, matplotlib `Figure`
without pyplot, and the plotted `data`); tables give Markdown + CSV with ours beside the paper's.
`write_figures` saves them all (PDF + SVG + PNG, index.md + index.html); `make_figures(results_dir, out)`
does everything for a folder laid out as `spinefuse reproduce` writes it."""

from __future__ import annotations

from .collect import figures_from_results, make_figures
from .force import ForceFigureConfig, figure_force_over_vertebra, figure_force_vs_setpoint
from .result import FigureResult
from .sessions import choose_cases, figure_predictions, figure_signals, load_reports
from .tables import figure_facet_errors, table_facets, table_ii, table_iii, table_iv_result
from .write import write_figures

__all__ = [
    "FigureResult",
    "ForceFigureConfig",
    "choose_cases",
    "figure_facet_errors",
    "figure_force_over_vertebra",
    "figure_force_vs_setpoint",
    "figure_predictions",
    "figure_signals",
    "figures_from_results",
    "load_reports",
    "make_figures",
    "table_facets",
    "table_ii",
    "table_iii",
    "table_iv_result",
    "write_figures",
]

"""Reports of one analysed session (`spinefuse.results.Analysis`).

`write_report(analysis, out_dir)` writes, whole or not at all:

- report.json: everything the analysis found, strict JSON (NaN as null): provenance (software versions,
  input SHA-256, model hashes, signal settings), the signals on the grid, per method its levels, per-sample
  classes and probabilities, scores and the labels (`report_dict`);
- levels.csv: one row per method × level, predicted and labelled (`levels_rows`);
- levels.png: the signals along the scan and each method's predicted levels (`result_figure`,
  `figure_data`; `FIGURE_MODULES` are what it imports, to import in the background beforehand, and
  `figure_process.FigureProcess` draws it in a helper process);
- report.md and report.html: the same readable report, the HTML self-contained (`report_markdown`,
  `report_html`).

`terminal_table` is the short level × method table the CLI prints. `reader.read_report` reads report.json
back, typed (what the figures and the cohort tables use). Positions are along the scan [mm] from the first
probe pose; robot base positions in metres in the data files and millimetres in the pages.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .document import REPORT_VERSION, json_ready, levels_csv, levels_rows, report_dict, report_json
    from .drawing import FIGURE_MODULES
    from .figure import figure_data, figure_png, result_figure
    from .html import report_html
    from .markdown import TerminalTable, report_markdown, terminal_table
    from .write import FILE_NAMES, ReportFiles, render_report, write_report

_HOMES = {
    "FIGURE_MODULES": "drawing",
    "FILE_NAMES": "write",
    "REPORT_VERSION": "document",
    "ReportFiles": "write",
    "TerminalTable": "markdown",
    "figure_data": "figure",
    "figure_png": "figure",
    "json_ready": "document",
    "levels_csv": "document",
    "levels_rows": "document",
    "render_report": "write",
    "report_dict": "document",
    "report_html": "html",
    "report_json": "document",
    "report_markdown": "markdown",
    "result_figure": "figure",
    "terminal_table": "markdown",
    "write_report": "write",
}
"""Where each name of the package lives: imported on first use, so that a module of the package (the
figure helper `python -m spinefuse.report.drawing` above all) does not import the others."""
__all__ = [
    "FIGURE_MODULES",
    "FILE_NAMES",
    "REPORT_VERSION",
    "ReportFiles",
    "TerminalTable",
    "figure_data",
    "figure_png",
    "json_ready",
    "levels_csv",
    "levels_rows",
    "render_report",
    "report_dict",
    "report_html",
    "report_json",
    "report_markdown",
    "result_figure",
    "terminal_table",
    "write_report",
]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{home}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])

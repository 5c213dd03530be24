"""Writing a report folder: report.json, levels.csv, levels.png, report.md and report.html.

Everything is rendered in memory first; then the five files are written into a hidden folder beside the
report folder and that folder is swapped in (`spinefuse.fsutil.write_folder`), so an interruption leaves
the old report or the new one, never a mix, and no temporary behind. A folder that holds anything but a
report is refused (`ConfigError`) rather than replaced.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from ..fsutil import write_folder
from .document import levels_csv, report_json
from .figure import figure_png
from .html import report_html
from .markdown import report_markdown

if TYPE_CHECKING:
    from ..results import Analysis


class ReportFiles(NamedTuple):
    """Paths of a written report."""

    json: Path
    csv: Path
    png: Path
    md: Path
    html: Path


FILE_NAMES = ReportFiles(
    Path("report.json"), Path("levels.csv"), Path("levels.png"), Path("report.md"), Path("report.html")
)


def render_report(
    analysis: Analysis, *, timed: bool = False, figure: Callable[[Analysis], bytes] = figure_png
) -> tuple[bytes, bytes, bytes, bytes, bytes]:
    """The five files' contents, in `ReportFiles` order; levels.png from `figure` (e.g.
    `figure_process.FigureProcess.png`).

    `timed`: first record in `analysis.timings_s` what rendering takes [s]: `report.figure` (levels.png)
    and `report` (the figure, levels.csv, report.md and report.html); the two small text files that show
    the timings are rendered again (~2 ms each) and report.json (~10–40 ms, not counted) last, so that
    every file shows the analysis' timings. Without it the files depend on the analysis only."""
    start = time.perf_counter()
    png = figure(analysis)
    if timed:
        analysis.timings_s["report.figure"] = time.perf_counter() - start
        report_markdown(analysis, figure_name=FILE_NAMES.png.name)
        report_html(analysis, png)
    csv = levels_csv(analysis).encode()
    if timed:
        analysis.timings_s["report"] = time.perf_counter() - start
    md = report_markdown(analysis, figure_name=FILE_NAMES.png.name).encode()
    html = report_html(analysis, png).encode()
    return (report_json(analysis).encode(), csv, png, md, html)


def write_report(
    analysis: Analysis,
    out_dir: str | Path,
    *,
    timed: bool = False,
    figure: Callable[[Analysis], bytes] = figure_png,
) -> ReportFiles:
    """Write the report of `analysis` into `out_dir` (created if missing), whole or not at all; returns the
    files' paths. A folder holding anything but a report's files is refused (`ConfigError`). `timed`:
    the report's own rendering time enters `analysis.timings_s` and the files (`render_report`); `figure`
    draws levels.png."""
    contents = render_report(analysis, timed=timed, figure=figure)
    out_dir = Path(out_dir)
    write_folder(out_dir, dict(zip((p.name for p in FILE_NAMES), contents, strict=True)))
    return ReportFiles(*(out_dir / name for name in FILE_NAMES))

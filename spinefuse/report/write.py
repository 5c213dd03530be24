"""Writing a report folder: report.json, levels.csv, levels.png, report.md and report.html.

Everything is rendered in memory first; then each file is written to a temporary name in the folder and
only when all five are written are they renamed into place (`os.replace`). A failure before the renames
leaves the folder's files as they were, and no temporary behind.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from .document import levels_csv, report_json
from .figure import figure_png
from .html import report_html
from .markdown import report_markdown

if TYPE_CHECKING:
    from ..analyze import Analysis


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
TEMP_SUFFIX = ".partial"


def render_report(analysis: Analysis) -> tuple[bytes, bytes, bytes, bytes, bytes]:
    """The five files' contents, in `ReportFiles` order."""
    png = figure_png(analysis)
    return (
        report_json(analysis).encode(),
        levels_csv(analysis).encode(),
        png,
        report_markdown(analysis, figure_name=FILE_NAMES.png.name).encode(),
        report_html(analysis, png).encode(),
    )


def _write_temp(path: Path, data: bytes) -> None:
    """Write `data` to the new file `path` (mode 0666 less the umask) and flush it to disk."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_report(analysis: Analysis, out_dir: str | Path) -> ReportFiles:
    """Write the report of `analysis` into `out_dir` (created if missing); returns the files' paths."""
    contents = render_report(analysis)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    final = ReportFiles(*(out_dir / name for name in FILE_NAMES))
    token = f"{os.getpid()}.{secrets.token_hex(4)}"
    temps: list[Path] = []
    try:
        for path, data in zip(final, contents, strict=True):
            tmp = out_dir / f".{path.name}.{token}{TEMP_SUFFIX}"
            temps.append(tmp)
            _write_temp(tmp, data)
        for tmp, path in zip(temps, final, strict=True):
            os.replace(tmp, path)
    finally:
        for tmp in temps:
            tmp.unlink(missing_ok=True)
    return final

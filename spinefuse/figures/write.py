"""`write_figures`: each figure as PDF + SVG + PNG, each table as Markdown + CSV, and an index (Markdown
and HTML) with every caption and every skipped figure's reason. Every file is written under a temporary
name, then renamed."""

from __future__ import annotations

import html
import io
from collections.abc import Sequence
from pathlib import Path

from ..fsutil import write_atomic
from ..notice import SIMULATED
from .result import FigureResult
from .style import RC

FIGURE_FORMATS = ("pdf", "svg", "png")
INDEX_MD = "index.md"
INDEX_HTML = "index.html"
PNG_DPI = 150


def _write(path: Path, content: bytes) -> None:
    write_atomic(path, content)


def _render(result: FigureResult, fmt: str) -> bytes:
    import matplotlib as mpl

    assert result.figure is not None
    buf = io.BytesIO()
    with mpl.rc_context(RC):
        result.figure.savefig(buf, format=fmt, dpi=PNG_DPI, metadata=None if fmt != "svg" else {"Date": None})
    return buf.getvalue()


def write_figures(results: Sequence[FigureResult], out_dir: str | Path, *, title: str = "Figures") -> Path:
    """Write every result into `out_dir` (figures: NAME.pdf/.svg/.png; tables: NAME.md/.csv) and the
    index; returns the path of index.md."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = [f"# {title}\n"]
    if any(r.simulated for r in results):
        md.append(f"**{SIMULATED}**: made (in part) from simulated data (spinefuse.sim), not people.\n")
    page = [f"<h1>{html.escape(title)}</h1>"]
    if any(r.simulated for r in results):
        page.append(f"<p><strong>{SIMULATED}</strong>: made (in part) from simulated data.</p>")
    skipped = [r for r in results if r.skipped]
    for r in results:
        if r.skipped:
            continue
        files: list[str] = []
        if r.figure is not None:
            for fmt in FIGURE_FORMATS:
                _write(out / f"{r.name}.{fmt}", _render(r, fmt))
                files.append(f"{r.name}.{fmt}")
        for suffix, content in r.tables.items():
            _write(out / f"{r.name}.{suffix}", content.encode())
            files.append(f"{r.name}.{suffix}")
        links = ", ".join(f"[{f}]({f})" for f in files)
        md.append(f"## {r.name}\n")
        if r.figure is not None:
            md.append(f"![{r.name}]({r.name}.png)\n")
        elif r.body_md:
            md.append(r.body_md)
        md.append(f"{r.caption}\n\nFiles: {links}\n")
        page.append(f"<h2>{html.escape(r.name)}</h2>")
        if r.figure is not None:
            page.append(f'<img src="{r.name}.svg" alt="{html.escape(r.name)}" style="max-width:100%">')
        page.append(f"<p>{html.escape(r.caption)}</p>")
        page.append("<p>" + " ".join(f'<a href="{f}">{f}</a>' for f in files) + "</p>")
    if skipped:
        md.append("## Skipped\n")
        page.append("<h2>Skipped</h2><ul>")
        for r in skipped:
            md.append(f"- {r.name}: skipped, {r.reason}")
            page.append(f"<li>{html.escape(r.name)}: skipped, {html.escape(r.reason)}</li>")
        md.append("")
        page.append("</ul>")
    doc = (
        '<!doctype html><html><head><meta charset="utf-8"><title>'
        + html.escape(title)
        + "</title></head><body>"
        + "\n".join(page)
        + "</body></html>\n"
    )
    _write(out / INDEX_HTML, doc.encode())
    _write(out / INDEX_MD, ("\n".join(md) + "\n").encode())
    return out / INDEX_MD

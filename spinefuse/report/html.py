"""report.html: one self-contained page (inline CSS, the figure as a data URI, no links, no scripts) with
the content of report.md."""

from __future__ import annotations

import base64
from html import escape
from typing import TYPE_CHECKING

from ..notice import simulated_title
from ..table import Table, html_table
from .colours import LEVEL_COLOURS
from .content import Banner, Block, Bullets, Heading, Image, Paragraph, report_blocks
from .document import session_name

if TYPE_CHECKING:
    from ..results import Analysis

CSS = """
body { font-family: system-ui, sans-serif; max-width: 75rem; margin: 2rem auto; padding: 0 1rem;
       color: #222; line-height: 1.4; }
h1 { font-size: 1.6rem; } h2 { font-size: 1.3rem; margin-top: 2rem; border-bottom: 1px solid #ccc; }
h3 { font-size: 1.1rem; }
.banner { background: #fff3cd; border: 2px solid #d39e00; padding: 0.6rem 1rem; font-weight: bold; }
table { border-collapse: collapse; margin: 0.5rem 0 1rem; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.2rem 0.5rem; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
td { font-variant-numeric: tabular-nums; }
.swatch { display: inline-block; width: 0.8em; height: 0.8em; margin-right: 0.3em; border-radius: 2px; }
figure { margin: 1rem 0; } figure img { max-width: 100%; }
figcaption { font-size: 0.9rem; color: #555; }
"""


def render_html(blocks: list[Block], png_bytes: bytes, title: str) -> str:
    """A complete HTML page of `blocks`, embedding `png_bytes` as the figure."""
    parts: list[str] = []
    for block in blocks:
        match block:
            case Heading(level, text):
                n = min(max(level, 1), 6)
                parts.append(f"<h{n}>{escape(text)}</h{n}>")
            case Banner(text):
                parts.append(f'<div class="banner">{escape(text)}</div>')
            case Paragraph(text):
                parts.append(f"<p>{escape(text)}</p>")
            case Bullets(items):
                parts.append("<ul>\n" + "\n".join(f"<li>{escape(i)}</li>" for i in items) + "\n</ul>")
            case Table():
                parts.append(html_table(block, LEVEL_COLOURS))
            case Image(alt, caption):
                data = base64.b64encode(png_bytes).decode("ascii")
                parts.append(
                    f'<figure><img alt="{escape(alt)}" src="data:image/png;base64,{data}">'
                    f"<figcaption>{escape(caption)}</figcaption></figure>"
                )
    body = "\n".join(parts)
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{escape(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n"
    )


def report_html(analysis: Analysis, png_bytes: bytes) -> str:
    """The report as one self-contained HTML page (the content of `report_markdown`), with the figure
    `png_bytes` (e.g. `figure.figure_png(analysis)`) embedded."""
    title = simulated_title(f"spinefuse report: {session_name(analysis)}", analysis.simulated)
    return render_html(report_blocks(analysis), png_bytes, title)

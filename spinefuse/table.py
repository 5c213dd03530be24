"""The one table type of spinefuse (`Table`) and its two renderings: a Markdown pipe table
(`markdown_table`) and an HTML table (`html_table`).

Every table spinefuse writes is built as a `Table` of plain-text cells and rendered here: the reports
(`report.content`), the cohort tables (`cohort.render`), the paper's Tables II–IV and the facet table
(`figures.tables`, `evaluate.levels`, `facet.evaluate`) and the study reports (`train`, `facet.train`,
`studies.unseen`, `reproduce`). Cells are escaped only here (`md_cell`, `html.escape`), so a caller never
writes '|' or '\\|' itself. This module imports nothing of spinefuse, so every layer can use it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from html import escape


@dataclass(frozen=True)
class Table:
    """Column headers and rows of plain-text cells, each row as long as `headers`; units belong in the
    headers (e.g. 'Distance [mm]')."""

    headers: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]

    @classmethod
    def of(cls, headers: Iterable[str], rows: Iterable[Iterable[str | int]]) -> Table:
        """A `Table` from any iterables; integer cells are written with `str`."""
        return cls(tuple(headers), tuple(tuple(str(c) for c in row) for row in rows))


def md_cell(text: str) -> str:
    """`text` as the content of one Markdown table cell: '|' escaped as '\\|', each line break as a space.
    Nothing else is changed (a table cell is read as inline Markdown, as the text it came from)."""
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(table: Table) -> str:
    """`table` as a pipe table: the header line, the alignment row ('|---|' per column) and one line per
    row, each cell padded by one space; lines joined by '\\n', no newline after the last."""
    lines = [
        "| " + " | ".join(md_cell(h) for h in table.headers) + " |",
        "|" + "---|" * len(table.headers),
    ]
    lines += ["| " + " | ".join(md_cell(c) for c in row) + " |" for row in table.rows]
    return "\n".join(lines)


def html_table(table: Table, swatches: Mapping[str, str] | None = None) -> str:
    """`table` as an HTML `<table>` with a `<thead>` and a `<tbody>`, every cell escaped. A body cell whose
    whole text is a key of `swatches` (e.g. a lumbar level) gets a coloured `<span class="swatch">` of the
    mapped CSS colour before its text."""
    colours = swatches or {}

    def cell(text: str, tag: str) -> str:
        colour = colours.get(text) if tag == "td" else None
        swatch = f'<span class="swatch" style="background:{colour}"></span>' if colour else ""
        return f"<{tag}>{swatch}{escape(text)}</{tag}>"

    head = "<tr>" + "".join(cell(h, "th") for h in table.headers) + "</tr>"
    body = "\n".join("<tr>" + "".join(cell(c, "td") for c in row) + "</tr>" for row in table.rows)
    return f"<table>\n<thead>{head}</thead>\n<tbody>\n{body}\n</tbody>\n</table>"

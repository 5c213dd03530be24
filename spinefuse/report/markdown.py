"""report.md (`report_markdown`) and the short table the CLI prints (`terminal_table`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

from ..table import Table, markdown_table
from .content import NOT_PREDICTED, Banner, Block, Bullets, Heading, Image, Paragraph, level_order, mm
from .content import report_blocks as report_blocks

if TYPE_CHECKING:
    from ..results import Analysis

_SPECIAL = str.maketrans({c: "\\" + c for c in "\\`*_<>|"})


def md_escape(text: str) -> str:
    """`text` of a heading, paragraph or bullet with the characters markdown would read as markup escaped,
    on one line. Table cells are escaped by the table renderer (`spinefuse.table.md_cell`)."""
    return " ".join(text.split("\n")).translate(_SPECIAL)


def render_markdown(blocks: list[Block], figure_name: str) -> str:
    """Markdown of `blocks`; the figure is linked as `figure_name` (relative to the page)."""
    parts: list[str] = []
    for block in blocks:
        match block:
            case Heading(level, text):
                parts.append(f"{'#' * level} {md_escape(text)}")
            case Banner(text):
                parts.append(f"> **{md_escape(text)}**")
            case Paragraph(text):
                parts.append(md_escape(text))
            case Bullets(items):
                parts.append("\n".join(f"- {md_escape(item)}" for item in items))
            case Table():
                parts.append(markdown_table(block))
            case Image(alt, caption):
                parts.append(f"![{md_escape(alt)}]({figure_name})\n\n*{md_escape(caption)}*")
    return "\n\n".join(parts) + "\n"


def report_markdown(analysis: Analysis, figure_name: str = "levels.png") -> str:
    """The report as markdown (the same content as `report_html`), linking the figure `figure_name`."""
    return render_markdown(report_blocks(analysis), figure_name)


class TerminalTable(NamedTuple):
    """A short table for the CLI: `headers` (Level, then one column per method) and `rows` of text."""

    headers: list[str]
    rows: list[list[str]]


def terminal_table(analysis: Analysis) -> TerminalTable:
    """Level × method: the predicted centre [mm]; with labels, '✓ IoU' / '✗ IoU' per labelled level (an
    abstained level is never ✓), and last rows of correct levels and of abstained / wrong / missed / false
    positives; '(abstained)' after a level below the confidence threshold. Methods that did not run read
    'not run' ('abstained' when their signals carry no vertebral pattern)."""
    labelled = analysis.labels is not None
    methods = list(analysis.methods.values())
    rows: list[list[str]] = []
    for level in level_order(analysis):
        row = [level]
        for m in methods:
            if not m.ran:
                row.append("abstained" if m.abstained else "not run")
                continue
            pred = next((lv for lv in m.levels if lv.level == level), None)
            score = next((s for s in m.scores.levels if s.level == level), None) if m.scores else None
            flag = " (abstained)" if pred is not None and pred.abstained else ""
            if score is not None:
                row.append(f"{'✓' if score.correct else '✗'} {score.iou:.2f}{flag}")
            elif pred is not None:
                row.append(f"{mm(pred.centre_mm)} mm" + (" (not labelled)" if labelled else "") + flag)
            else:
                row.append(NOT_PREDICTED)
        rows.append(row)
    if labelled:
        rows.append(
            ["correct"]
            + [f"{m.scores.n_correct}/{m.scores.n_levels}" if m.scores else "not run" for m in methods]
        )
        rows.append(
            ["abstained/wrong/missed/false+"]
            + [
                f"{m.scores.n_abstained}/{m.scores.n_wrong}/{m.scores.n_missed}/{m.scores.n_false_positives}"
                if m.scores
                else "not run"
                for m in methods
            ]
        )
    return TerminalTable(["Level", *(m.name for m in methods)], rows)

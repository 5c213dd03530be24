"""The one table type and its renderers: exact Markdown (escaping, alignment row) and exact HTML."""

from __future__ import annotations

from spinefuse.evaluate.levels import TableIV, TableIVRow
from spinefuse.facet.evaluate import PAPER_FACETS
from spinefuse.table import Table, html_table, markdown_table, md_cell


def test_md_cell_escapes_pipes_and_joins_lines_and_nothing_else() -> None:
    assert md_cell("a|b\nc||d") == "a\\|b c\\|\\|d"
    assert md_cell("line one\n\nline two") == "line one  line two"
    plain = "session_01 *x* <23 \\ ≥ 15 N – 1.0 ± 0.2"
    assert md_cell(plain) == plain


def test_markdown_table_exact_with_escaped_cells_and_alignment_row() -> None:
    table = Table(("Name", "Why | how"), (("s1", "no frames\nat all"), ("s|2", ""), ("s3", "a\\|b")))
    assert markdown_table(table) == (
        "| Name | Why \\| how |\n|---|---|\n| s1 | no frames at all |\n| s\\|2 |  |\n| s3 | a\\\\|b |"
    )


def test_markdown_table_alignment_row_has_one_column_per_header_even_without_rows() -> None:
    assert markdown_table(Table(("a", "b", "c"), ())) == "| a | b | c |\n|---|---|---|"
    assert markdown_table(Table(("only",), (("x",),))) == "| only |\n|---|\n| x |"


def test_table_of_writes_integers_and_takes_any_iterables() -> None:
    table = Table.of(iter(["level", "n"]), ([f"L{k}", k] for k in (5, 4)))
    assert table == Table(("level", "n"), (("L5", "5"), ("L4", "4")))
    assert markdown_table(table) == "| level | n |\n|---|---|\n| L5 | 5 |\n| L4 | 4 |"


def test_html_table_exact_escaped_with_swatches_on_body_cells_only() -> None:
    table = Table(("L3", "<b>Note</b>"), (("L3", 'a & b | "c"'), ("L9", "")))
    assert html_table(table, {"L3": "#7570b3"}) == (
        "<table>\n"
        "<thead><tr><th>L3</th><th>&lt;b&gt;Note&lt;/b&gt;</th></tr></thead>\n"
        "<tbody>\n"
        '<tr><td><span class="swatch" style="background:#7570b3"></span>L3</td>'
        "<td>a &amp; b | &quot;c&quot;</td></tr>\n"
        "<tr><td>L9</td><td></td></tr>\n"
        "</tbody>\n"
        "</table>"
    )
    assert "swatch" not in html_table(table)


def test_table_iv_and_facet_table_render_through_the_one_renderer() -> None:
    iv = TableIV(
        (
            TableIVRow("fusion", 2, 7, 10, 9, 1.5, 0.25, n_abstained=2, n_wrong=1, n_false_positives=1),
            TableIVRow("prior", 2, 3, 10, 0, None, None, n_missed=7),
        )
    )
    assert iv.to_markdown() == (
        "| Method | Correctly classified (paper) | Correctly classified (ours) | Distance [mm] (paper) "
        "| Distance [mm] (ours) | Abstained / wrong / missed (ours) | False positives (ours) |\n"
        "|---|---|---|---|---|---|---|\n"
        "| Fusion | 20/20 | 7/10 | 3.47 ± 2.78 | 1.50 ± 0.25 | 2 / 1 / 0 | 1 |\n"
        "| prior | – | 3/10 | – | – | 0 / 0 / 7 | 0 |\n"
    )
    assert iv.to_markdown() == markdown_table(iv.to_table()) + "\n"
    facets = PAPER_FACETS.to_table(title="paper again")
    assert facets.headers[1:3] == ("paper again: planes", "paper again: error [mm]")
    assert facets.rows[0][:2] == ("within 5 mm", f"{PAPER_FACETS.within}/{PAPER_FACETS.n}")
    assert PAPER_FACETS.markdown() == markdown_table(PAPER_FACETS.to_table()) + "\n"

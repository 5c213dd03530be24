"""report.md, report.html and the CLI's terminal table: the same content, units, escaping, no links."""

from __future__ import annotations

import base64
import re
from dataclasses import replace
from html.parser import HTMLParser

from spinefuse.evaluate.levels import table_iv
from spinefuse.report import report_html, report_markdown, terminal_table
from spinefuse.report.colours import LEVEL_COLOURS
from spinefuse.report.content import SIMULATED_BANNER, base_mm, mm
from spinefuse.report.markdown import md_escape
from spinefuse.results import Analysis

PNG = b"\x89PNG\r\n\x1a\nnot really a png"


def _level_row_prefix(analysis: Analysis, variant: str) -> list[str]:
    method = analysis.methods[variant]  # type: ignore[index]
    return [
        " | ".join([lv.level, mm(lv.start_mm), mm(lv.end_mm), mm(lv.centre_mm), *base_mm(lv)])
        for lv in method.levels
    ]


def test_markdown_has_banner_levels_scores_and_provenance(analysis: Analysis) -> None:
    md = report_markdown(analysis)
    assert md.startswith("# Level localisation: S1-10N-40mms\n")
    assert f"> **{SIMULATED_BANNER}**" in md
    assert "![Signals and predicted levels along the scan](levels.png)" in md
    assert "| Level | Start [mm] | End [mm] | Centre [mm] | Robot base x [mm] |" in md
    assert "| Relied on force [%] | Relied on US [%] | Either [%] |" in md  # fusion's table
    lines = md.splitlines()
    n_levels = 0
    for variant, method in analysis.methods.items():
        assert f"### {method.name}" in lines
        for prefix in _level_row_prefix(analysis, variant):
            assert any(line.startswith(f"| {prefix} | ") for line in lines), prefix
            n_levels += 1
        if not method.levels:
            assert "Ran, but predicted no lumbar level." in md
    assert n_levels > 0
    for lv in (lv for m in analysis.methods.values() for lv in m.levels):
        assert mm(lv.centre_mm) in md
    scores = {m.name: [m.scores] for m in analysis.methods.values() if m.scores is not None}
    raw = {m.name: [m.raw_scores] for m in analysis.methods.values() if m.raw_scores is not None}
    assert len(raw) == len(scores) > 0
    assert table_iv(scores, raw=raw).to_markdown() in md  # the Table IV layout, verbatim, decoded and raw
    assert "| Fusion (raw argmax) | 20/20 | " in md
    for method in analysis.methods.values():
        assert method.scores is not None
        for s in method.scores.levels:
            assert (
                f"| {method.name} | {s.level} | " in md
                and f"| {s.iou:.2f} | {s.status} | {mm(s.distance_mm)} |" in md
            )
    assert analysis.input_sha256 in md
    assert analysis.models["frame_cnn"]["weights_sha256"] in md
    for loc in analysis.models["localisers"].values():
        assert loc["weights_sha256"] in md
    assert "| Force filter | spatial: space domain, drift 0.00666667 / low-pass 0.0666667 cycles/mm" in md
    assert "| Software: torch | " in md and "| Stage | Time [s] |" in md and "| open | " in md


def test_markdown_and_html_show_why_a_method_did_not_run(no_frames: Analysis) -> None:
    reason = no_frames.signals.missing["us"]
    md = report_markdown(no_frames, figure_name="fig.png")
    html = report_html(no_frames, PNG)
    assert md.count(f"Not run: {reason}") == 1 and html.count(f"<p>Not run: {reason}</p>") == 1  # US only
    assert "| ultrasound | missing |  | " + reason + " |" in md
    assert "](fig.png)" in md
    assert "Not scored (did not run): US." in md
    assert "The ultrasound input is missing from the recording: fusion gives the force-only levels." in md
    force = no_frames.methods["force"]
    assert table_iv({"force": [force.scores]}, raw={"force": [force.raw_scores]}).to_markdown() in md  # type: ignore[list-item]


def test_markdown_and_html_show_the_signal_check(checked: Analysis, analysis: Analysis) -> None:
    us = checked.signal_quality["us"]
    assert not us.informative and checked.methods["us"].abstained  # an untrained CNN: no vertebral pattern
    md = report_markdown(checked, figure_name="fig.png")
    html = report_html(checked, PNG)
    row = (
        f"| ultrasound | not informative here | {us.band_fraction:.2f} (≥ 0.6) | "
        f"{us.autocorrelation:.2f} (≥ 0.35) | "
    )
    assert "## Signal check" in md and row in md
    assert md_escape(f"Abstained (no levels reported): {checked.methods['us'].reason}") in md
    assert "not informative here" in html and "Abstained (no levels reported)" in html
    assert "Trained ranges unknown: the model bundle does not record them." in md  # written without ranges
    assert "| ultrasound | yes |" not in md
    assert "The check is off: the figures are shown, no method abstained on them." in report_markdown(
        analysis
    )


def test_unlabelled_markdown_has_no_scores(unlabelled: Analysis) -> None:
    md = report_markdown(unlabelled)
    assert "Scores against the labels" not in md and "Correctly classified" not in md
    assert "no level labels: predictions only, no scores" in md
    for variant in unlabelled.methods:
        for prefix in _level_row_prefix(unlabelled, variant):
            assert f"| {prefix} | " in md


class _Collect(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.urls: list[str] = []
        self.cells: list[str] = []
        self._in_cell = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        self.urls += [v or "" for k, v in attrs if k in ("src", "href", "action", "data")]
        if tag in ("td", "th"):
            self._in_cell = True
            self.cells.append("")

    def handle_endtag(self, tag: str) -> None:
        self._in_cell = self._in_cell and tag not in ("td", "th")

    def handle_data(self, data: str) -> None:
        if self._in_cell:
            self.cells[-1] += data


def test_html_is_self_contained_with_the_markdowns_content(analysis: Analysis) -> None:
    html = report_html(analysis, PNG)
    parser = _Collect()
    parser.feed(html)
    assert html.startswith("<!DOCTYPE html>") and "style" in parser.tags
    assert not {"script", "link", "iframe", "object"} & set(parser.tags)
    assert parser.urls == ["data:image/png;base64," + base64.b64encode(PNG).decode()]
    without_image = html.replace(parser.urls[0], "")
    assert "http" not in without_image.lower() and "url(" not in without_image
    assert '<div class="banner">SIMULATED: ' in html
    cells = parser.cells
    for variant, method in analysis.methods.items():
        assert f"<h3>{method.name}</h3>" in html
        for lv in method.levels:
            i = next(
                i
                for i in range(len(cells) - 6)
                if cells[i : i + 4] == [lv.level, mm(lv.start_mm), mm(lv.end_mm), mm(lv.centre_mm)]
            )
            assert tuple(cells[i + 4 : i + 7]) == base_mm(lv), variant
    for line in (
        table_iv(
            {m.name: [m.scores] for m in analysis.methods.values() if m.scores is not None},
            raw={m.name: [m.raw_scores] for m in analysis.methods.values() if m.raw_scores is not None},
        )
        .to_markdown()
        .splitlines()[2:]
    ):
        row = [c.strip() for c in line.strip("|").split("|")]
        assert any(cells[i : i + len(row)] == row for i in range(len(cells))), row
    assert analysis.input_sha256 in html and "Centre [mm]" in html and "Time [s]" in html
    assert f'<td><span class="swatch" style="background:{LEVEL_COLOURS["L3"]}"></span>L3</td>' in html


def test_html_and_markdown_escape_text(analysis: Analysis) -> None:
    evil = replace(analysis, warnings=("<script>alert('x')</script> | *bold* & more",))
    html = report_html(evil, PNG)
    assert "<script>" not in html and "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt;" in html
    assert "&amp; more" in html
    md = report_markdown(evil)
    assert "- \\<script\\>alert('x')\\</script\\> \\| \\*bold\\* & more" in md


def test_terminal_table(analysis: Analysis, unlabelled: Analysis, no_frames: Analysis) -> None:
    headers, rows = terminal_table(analysis)
    assert headers == ["Level", "Fusion", "Force", "US"]
    assert [r[0] for r in rows] == ["L5", "L4", "L3", "L2", "L1", "correct", "abstained/wrong/missed/false+"]
    for j, method in enumerate(analysis.methods.values(), start=1):
        assert method.scores is not None
        abstained = {lv.level for lv in method.levels if lv.abstained}
        for i, s in enumerate(method.scores.levels):
            flag = " (abstained)" if s.level in abstained else ""
            assert rows[i][j] == f"{'✓' if s.correct else '✗'} {s.iou:.2f}{flag}"
            assert not (s.correct and flag)  # an abstained level is never ✓
        sc = method.scores
        assert rows[-2][j] == f"{sc.n_correct}/5"
        assert rows[-1][j] == f"{sc.n_abstained}/{sc.n_wrong}/{sc.n_missed}/{sc.n_false_positives}"
        assert sc.n_correct + sc.n_abstained + sc.n_wrong + sc.n_missed == 5
    assert any("✓" in c for r in rows for c in r)
    assert any("✗" in c and "(abstained)" in c for r in rows for c in r)

    headers, rows = terminal_table(unlabelled)
    assert "correct" not in [r[0] for r in rows]
    for j, method in enumerate(unlabelled.methods.values(), start=1):
        centres = {
            lv.level: f"{mm(lv.centre_mm)} mm" + (" (abstained)" if lv.abstained else "")
            for lv in method.levels
        }
        assert {r[0]: r[j] for r in rows if r[j] != "–"} == centres
    assert all(re.fullmatch(r"-?\d+\.\d mm( \(abstained\))?|–", c) for r in rows for c in r[1:])

    headers, rows = terminal_table(no_frames)
    assert headers[1:] == ["Fusion", "Force", "US"]
    assert all(r[1] == r[2] != "not run" and r[3] == "not run" for r in rows)  # fusion gives force's levels


def test_report_table_cells_are_escaped_by_the_table_renderer(no_frames: Analysis) -> None:
    reason = "no frames on /cam|era_0\nsee <notes>"
    evil = replace(no_frames, signals=replace(no_frames.signals, missing={"us": reason}))
    md = report_markdown(evil)
    assert "\n| ultrasound | missing |  | no frames on /cam\\|era_0 see <notes> |\n" in md
    html = report_html(evil, PNG)
    row = "<tr><td>ultrasound</td><td>missing</td><td></td>"
    assert row + "<td>no frames on /cam|era_0\nsee &lt;notes&gt;</td></tr>" in html

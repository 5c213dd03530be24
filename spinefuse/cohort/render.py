"""The cohort's tables rendered and written: `write_cohort_report(out_dir)` writes into ``out_dir/report/``,
all or none, groups.csv (one row per grouping × group × method), sessions.csv (one row per session ×
method), failures.csv, report.md and a self-contained report.html.

The numbers come from `cohort.aggregate` (`load_results`, `group_rows`); this module only lays them out.
Every table is a `spinefuse.table.Table`, rendered by `markdown_table` and `html_table`. Simulated sessions
are marked SIMULATED in every file.
"""

from __future__ import annotations

import csv
import html
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import NamedTuple

from ..fsutil import write_folder
from ..levels.scheme import METHOD_NAMES, METHODS
from ..notice import SIMULATED, SIMULATOR
from ..protocol import BMI_THRESHOLD, HIGH_SETPOINT_N, LOW_SETPOINT_N
from ..table import Table, html_table, markdown_table
from .aggregate import GROUPINGS, UNKNOWN, CohortResults, GroupRow, group_rows, load_results

REPORT_DIR = "report"
REPORT_FILES = ("groups.csv", "sessions.csv", "failures.csv", "report.md", "report.html")
GROUPING_TITLES = {
    "all": "All sessions",
    "split": "By split",
    "subject": "By subject",
    "bmi": "By BMI group",
    "set point": "By force set point",
    "speed": "By scan speed",
    "parameters": "By acquisition parameters",
}


def _opt(value: float | int | str | None, fmt: str = "{}") -> str:
    return "" if value is None else fmt.format(value)


def groups_csv(rows: Sequence[GroupRow]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*GroupRow._fields[:7], "correct_pct", *GroupRow._fields[7:]])
    for r in rows:
        w.writerow(
            [
                *r[:7],
                _opt(r.correct_pct, "{:.1f}"),
                r.n_distances,
                _opt(r.distance_mean_mm, "{:.6f}"),
                _opt(r.distance_std_mm, "{:.6f}"),
                r.simulated,
                r.n_abstained,
                r.n_wrong,
                r.n_missed,
                r.n_false_positives,
            ]
        )
    return buf.getvalue()


SESSION_COLUMNS = (
    "session_id",
    "subject_id",
    "dataset",
    "split",
    "bmi",
    "force_setpoint_n",
    "speed_mm_s",
    "simulated",
    "method",
    "ran",
    "n_correct",
    "n_abstained",
    "n_wrong",
    "n_missed",
    "n_false_positives",
    "n_levels",
    "mean_distance_mm",
    "not_run_reason",
)


def _simulated_cell(value: bool | None) -> str:
    return UNKNOWN if value is None else ("yes" if value else "no")


def sessions_csv(results: CohortResults) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SESSION_COLUMNS)
    for s in results.completed:
        for m in METHODS:
            sc = s.scores.get(m)
            w.writerow(
                [
                    s.session_id,
                    s.subject_id,
                    _opt(s.dataset),
                    s.split or "",
                    _opt(s.bmi),
                    _opt(s.force_setpoint_n),
                    _opt(s.speed_mm_s),
                    _simulated_cell(s.simulated),
                    m,
                    "no" if m in s.not_run else "yes",
                    _opt(None if sc is None else sc.n_correct),
                    _opt(None if sc is None else sc.n_abstained),
                    _opt(None if sc is None else sc.n_wrong),
                    _opt(None if sc is None else sc.n_missed),
                    _opt(None if sc is None else sc.n_false_positives),
                    _opt(None if sc is None else sc.n_levels),
                    _opt(None if sc is None else sc.mean_distance_mm, "{:.6f}"),
                    s.not_run.get(m, ""),
                ]
            )
    return buf.getvalue()


def failures_csv(results: CohortResults) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["session_id", "subject_id", "path", "error"])
    for s in results.failures:
        w.writerow([s.session_id, s.subject_id, s.path, s.error or ""])
    return buf.getvalue()


class Section(NamedTuple):
    """One part of the report: its title, its table (left out when it has no rows) and notes below it."""

    title: str
    table: Table
    notes: tuple[str, ...] = ()


def _distance(mean: float | None, std: float | None) -> str:
    if mean is None:
        return "–"
    return f"{mean:.2f} ± {std:.2f}" if std is not None else f"{mean:.2f}"


def _sections(results: CohortResults, rows: Sequence[GroupRow]) -> list[Section]:
    sections: list[Section] = []
    names = [METHOD_NAMES.get(m, m) for m in METHODS]
    headers = (
        "Group",
        "Sessions",
        *(h for n in names for h in (f"{n} correct", f"{n} distance [mm]")),
    )
    partial = False
    for grouping in GROUPINGS:
        mine = [r for r in rows if r.grouping == grouping]
        groups = list(dict.fromkeys(r.group for r in mine))
        table: list[tuple[str, ...]] = []
        for group in groups:
            cells: list[str] = []
            of_group = [x for x in mine if x.group == group]
            for m in METHODS:
                r = next(x for x in of_group if x.method == m)
                mark = ""
                if r.n_scored < r.n_sessions:
                    mark, partial = " †", True
                pct = f" ({r.correct_pct:.0f} %)" if r.correct_pct is not None else ""
                declined = f", {r.n_abstained} abstained" if r.n_abstained else ""
                cells += [
                    (f"{r.n_correct}/{r.n_levels}{pct}{declined}" if r.n_levels else "–") + mark,
                    _distance(r.distance_mean_mm, r.distance_std_mm),
                ]
            label = group
            if results.simulated == "some":  # a mixed cohort: say which groups are simulated
                marks = {"yes": f" ({SIMULATED})", "some": f" (partly {SIMULATED})"}
                label += marks.get(of_group[0].simulated, "")
            table.append((label, str(of_group[0].n_sessions), *cells))
        sections.append(Section(GROUPING_TITLES[grouping], Table(headers, tuple(table))))
    if partial:
        last = sections[-1]
        sections[-1] = last._replace(
            notes=(
                "† the method was scored on fewer sessions than the group has (it did not run, or the "
                "session has no level labels); see 'Not scored'.",
            )
        )
    failures = results.failures
    sections.append(
        Section(
            f"Failures ({len(failures)})",
            Table(
                ("Session", "Subject", "File", "Error"),
                tuple((s.session_id, s.subject_id, s.path, s.error or "") for s in failures),
            ),
            () if failures else ("No session failed.",),
        )
    )
    unscored: list[tuple[str, ...]] = []
    for s in results.completed:
        if not s.labelled:
            unscored.append((s.session_id, "all", "the session has no level labels"))
        for method, reason in s.not_run.items():
            if method in s.scores:  # abstained as a whole: scored, every level abstained
                continue
            unscored.append((s.session_id, METHOD_NAMES.get(method, method), f"not run: {reason}"))
    if unscored:
        sections.append(Section("Not scored", Table(("Session", "Method", "Why"), tuple(unscored))))
    return sections


def _cohort_name(results: CohortResults) -> str:
    manifest = str(results.run.get("manifest", ""))
    try:
        name = json.loads(Path(manifest).read_text()).get("name")
    except (OSError, ValueError, AttributeError):
        name = None
    return str(name or Path(manifest).name or results.out_dir.name)


def _banner(results: CohortResults) -> str | None:
    mark = results.simulated
    if mark == "yes":
        return f"{SIMULATED}: every session is simulated ({SIMULATOR}), not a recording of a person."
    if mark == "some":
        n = sum(1 for s in results.completed if s.simulated)
        return f"{SIMULATED}: {n} of {len(results.completed)} sessions are simulated ({SIMULATOR})."
    return None


def _facts(results: CohortResults) -> list[str]:
    run = results.run
    counts = run.get("counts", {})
    selection = ", ".join(f"{k} {v}" for k, v in (run.get("selection") or {}).items() if v is not None)
    facts = []
    if run.get("manifest"):
        facts.append(f"Manifest: {run['manifest']}" + (f" ({selection})" if selection else ""))
    if run.get("models"):
        facts.append(f"Models: {run['models']} (SHA-256 {str(run.get('models_sha256', ''))[:12]}…)")
    if run.get("config_sha256"):
        facts.append(f"Configuration SHA-256: {str(run['config_sha256'])[:12]}…")
    when = ", ".join(str(run[k]) for k in ("started", "executor") if run.get(k))
    if run.get("wall_s") is not None:
        when += f", {run['wall_s']} s"
    facts.append(
        (f"Run: {when}; " if when else "")
        + f"{len(results.sessions)} sessions: {counts.get('computed', 0)} computed, "
        f"{counts.get('cached', 0)} cached, {counts.get('failed', 0)} failed"
    )
    facts.append(
        "Correct: a labelled level whose predicted run has IoU > 0.5 with its label. Distance: |predicted − "
        "labelled centre| [mm] over every predicted labelled level, mean ± std (population std). "
        f"BMI groups: the paper's set-point rule ({LOW_SETPOINT_N:g} N below BMI {BMI_THRESHOLD:g}, "
        f"{HIGH_SETPOINT_N:g} N from it)."
    )
    return facts


def report_markdown(results: CohortResults, rows: Sequence[GroupRow]) -> str:
    lines = [f"# Cohort report: {_cohort_name(results)}", ""]
    banner = _banner(results)
    if banner:
        lines += [f"> **{banner}**", ""]
    lines += [f"- {f}" for f in _facts(results)] + [""]
    for sec in _sections(results, rows):
        lines += [f"## {sec.title}", ""]
        if sec.table.rows:
            lines += [markdown_table(sec.table), ""]
        lines += [*sec.notes, ""] if sec.notes else []
    return "\n".join(lines).rstrip() + "\n"


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2rem auto;max-width:72rem;
color:#1b1b1b;padding:0 1rem}
table{border-collapse:collapse;margin:0.5rem 0 1.5rem}
th,td{border:1px solid #c8c8c8;padding:0.3rem 0.6rem;text-align:left;vertical-align:top}
th{background:#f0f0f0}td.num{text-align:right}
.banner{background:#fff3cd;border:2px solid #b58100;padding:0.6rem 1rem;font-weight:bold}
.facts{color:#444}
"""


def report_html(results: CohortResults, rows: Sequence[GroupRow]) -> str:
    esc = html.escape
    title = f"Cohort report: {_cohort_name(results)}"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{esc(title)}</h1>",
    ]
    banner = _banner(results)
    if banner:
        parts.append(f'<p class="banner">{esc(banner)}</p>')
    parts.append('<ul class="facts">' + "".join(f"<li>{esc(f)}</li>" for f in _facts(results)) + "</ul>")
    for sec in _sections(results, rows):
        parts.append(f"<h2>{esc(sec.title)}</h2>")
        if sec.table.rows:
            parts.append(html_table(sec.table))
        parts += [f"<p>{esc(n)}</p>" for n in sec.notes]
    created = datetime.now(UTC).isoformat(timespec="seconds")
    parts.append(f'<p class="facts">Written {esc(created)} by spinefuse cohort report.</p></body></html>')
    return "\n".join(parts) + "\n"


class CohortReportFiles(NamedTuple):
    groups_csv: Path
    sessions_csv: Path
    failures_csv: Path
    md: Path
    html: Path


@dataclass(frozen=True)
class CohortReport:
    """The tables of a run folder and where they were written."""

    results: CohortResults
    rows: tuple[GroupRow, ...]
    files: CohortReportFiles


def write_cohort_report(out_dir: str | Path) -> CohortReport:
    """Tabulate the latest run in `out_dir` and write ``out_dir/report/`` (all files or none)."""
    results = load_results(out_dir)
    rows = group_rows(results)
    contents = (
        groups_csv(rows),
        sessions_csv(results),
        failures_csv(results),
        report_markdown(results, rows),
        report_html(results, rows),
    )
    written = write_folder(
        results.out_dir / REPORT_DIR,
        {name: text.encode() for name, text in zip(REPORT_FILES, contents, strict=True)},
    )
    files = CohortReportFiles(*(written[name] for name in REPORT_FILES))
    return CohortReport(results, tuple(rows), files)

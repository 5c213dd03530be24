"""Cohort tables: the per-session scores of a run (`run.json` + each session's `result.json`), grouped.

For every grouping (all sessions, manifest split, subject, BMI group, force set point, scan speed, and
whether the session ran at the paper's optimal parameters for its subject) and each method (force, US,
fusion): the correctly classified levels summed over the group's sessions and the distance mean ± std
[mm] over every predicted labelled level (`evaluate.levels.table_iv`, population std). BMI groups follow
the paper's set-point rule (`protocol.BMI_THRESHOLD`): below 23 and from 23 kg/m². A method counts on the
sessions where it ran and the session has level labels; failed sessions are listed, never counted.

BMI, set point and speed come from the manifest, completed (never overridden) by the recording's metadata.
The tables cover the sessions of the latest run in the folder (`run.json`).

`write_cohort_report(out_dir)` writes into ``out_dir/report/``, all or none: groups.csv (one row per
grouping × group × method), sessions.csv (one row per session × method), failures.csv, report.md and a
self-contained report.html. Simulated sessions are marked SIMULATED in every file.
"""

from __future__ import annotations

import csv
import html
import io
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

from ..errors import ConfigError
from ..evaluate.levels import METHOD_NAMES, PAPER_TABLE_IV, LevelScore, SessionScores, table_iv
from ..fsutil import write_folder
from ..protocol import BMI_THRESHOLD, is_optimal
from .cache import RESULT_FILE
from .run import RUN_KIND, SUMMARY_FILE

REPORT_DIR = "report"
REPORT_FILES = ("groups.csv", "sessions.csv", "failures.csv", "report.md", "report.html")
METHODS: tuple[str, ...] = tuple(PAPER_TABLE_IV)
"""force, us, fusion: the paper's order."""
GROUPINGS: tuple[str, ...] = ("all", "split", "subject", "bmi", "set point", "speed", "parameters")
GROUPING_TITLES = {
    "all": "All sessions",
    "split": "By split",
    "subject": "By subject",
    "bmi": "By BMI group",
    "set point": "By force set point",
    "speed": "By scan speed",
    "parameters": "By acquisition parameters",
}
UNKNOWN = "unknown"


@dataclass(frozen=True)
class CohortSession:
    """One session of the run, with its scores per method when it has a result."""

    session_id: str
    subject_id: str
    path: str
    status: str
    dataset: int | str | None = None
    split: str | None = None
    bmi: float | None = None
    force_setpoint_n: float | None = None
    speed_mm_s: float | None = None
    error: str | None = None
    simulated: bool | None = None
    labelled: bool = False
    scores: dict[str, SessionScores] = field(default_factory=dict)
    """Scores of each method that ran (on a labelled session)."""
    not_run: dict[str, str] = field(default_factory=dict)
    """Why a method did not run."""

    @property
    def ok(self) -> bool:
        return self.status != "failed"


@dataclass(frozen=True)
class CohortResults:
    """The sessions of a run folder's latest run."""

    out_dir: Path
    run: dict[str, Any]
    sessions: tuple[CohortSession, ...]

    @property
    def completed(self) -> tuple[CohortSession, ...]:
        return tuple(s for s in self.sessions if s.ok)

    @property
    def failures(self) -> tuple[CohortSession, ...]:
        return tuple(s for s in self.sessions if not s.ok)

    @property
    def simulated(self) -> str:
        """'yes' (every completed session is simulated), 'no', 'some' or 'unknown'."""
        return simulated_mark(self.completed)


def simulated_mark(sessions: Sequence[CohortSession]) -> str:
    flags = {s.simulated for s in sessions}
    if not flags or flags == {None}:
        return UNKNOWN
    if flags == {True}:
        return "yes"
    if True in flags:
        return "some"
    return "no"


def scores_from_dict(doc: dict[str, Any]) -> SessionScores:
    """`SessionScores` back from its `to_dict()` (levels, frame accuracy and edit; not the F1 counts)."""
    levels = []
    for d in doc.get("levels", []):
        predicted = None
        if d.get("predicted_start_mm") is not None and d.get("predicted_end_mm") is not None:
            predicted = (float(d["predicted_start_mm"]), float(d["predicted_end_mm"]))
        levels.append(
            LevelScore(
                str(d["level"]),
                (float(d["labelled_start_mm"]), float(d["labelled_end_mm"])),
                predicted,
                float(d.get("iou") or 0.0),
                bool(d.get("correct")),
                None if d.get("distance_mm") is None else float(d["distance_mm"]),
                int(d.get("n_runs") or 0),
            )
        )

    def number(key: str) -> float:
        v = doc.get(key)
        return float("nan") if v is None else float(v)

    return SessionScores(
        levels=tuple(levels),
        frame_accuracy=number("frame_accuracy_pct"),
        edit=number("edit"),
        session=str(doc.get("session", "")),
        min_length=int(doc.get("min_length") or 1),
    )


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None


def _session(entry: dict[str, Any], out_dir: Path) -> CohortSession:
    base: dict[str, Any] = {
        "session_id": str(entry["session_id"]),
        "subject_id": str(entry.get("subject_id", "")),
        "path": str(entry.get("path", "")),
        "status": str(entry.get("status", "failed")),
        "dataset": entry.get("dataset"),
        "split": entry.get("split"),
        "bmi": _number(entry.get("bmi")),
        "force_setpoint_n": _number(entry.get("force_setpoint_n")),
        "speed_mm_s": _number(entry.get("speed_mm_s")),
        "error": entry.get("error"),
        "simulated": entry.get("simulated"),
    }
    if base["status"] == "failed":
        return CohortSession(**base)
    result = out_dir / str(entry.get("result") or "") / RESULT_FILE
    try:
        doc = json.loads(result.read_text())
        methods = doc["methods"]
    except (OSError, ValueError, KeyError, TypeError):
        base["status"] = "failed"
        base["error"] = f"{result}: result missing or unreadable; run `spinefuse cohort run` again"
        return CohortSession(**base)
    recording = doc.get("recording") or {}
    for key in ("bmi", "force_setpoint_n", "speed_mm_s"):
        if base[key] is None:
            base[key] = _number(recording.get(key))
    base["simulated"] = doc.get("simulated")
    base["labelled"] = bool(doc.get("labelled"))
    scores = {v: scores_from_dict(m["scores"]) for v, m in methods.items() if m.get("scores") is not None}
    not_run = {v: str(m.get("reason")) for v, m in methods.items() if not m.get("ran")}
    return CohortSession(**base, scores=scores, not_run=not_run)


def load_results(out_dir: str | Path) -> CohortResults:
    """The sessions of the latest run in `out_dir` (its run.json), with their scores."""
    out = Path(out_dir)
    path = out / SUMMARY_FILE
    try:
        run = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(
            f"{out}: no cohort run here (no {SUMMARY_FILE}); run `spinefuse cohort run MANIFEST --out {out}`"
        ) from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not readable as JSON ({exc})") from None
    if not isinstance(run, dict) or run.get("kind") != RUN_KIND:
        raise ConfigError(f"{path}: not a spinefuse cohort run summary")
    sessions = tuple(_session(e, out) for e in run.get("sessions", []))
    return CohortResults(out, run, sessions)


# --- grouping ------------------------------------------------------------------------------------


def bmi_group(bmi: float | None) -> str:
    if bmi is None:
        return UNKNOWN
    return f"< {BMI_THRESHOLD:g}" if bmi < BMI_THRESHOLD else f"≥ {BMI_THRESHOLD:g}"


def _value_group(value: float | None, unit: str) -> str:
    return UNKNOWN if value is None else f"{value:g} {unit}"


GROUP_OF: dict[str, Callable[[CohortSession], str]] = {
    "all": lambda s: "all",
    "split": lambda s: s.split or "(in no split)",
    "subject": lambda s: s.subject_id,
    "bmi": lambda s: bmi_group(s.bmi),
    "set point": lambda s: _value_group(s.force_setpoint_n, "N"),
    "speed": lambda s: _value_group(s.speed_mm_s, "mm/s"),
    "parameters": lambda s: (
        "optimal (paper's rule)" if is_optimal(s.bmi, s.force_setpoint_n, s.speed_mm_s) else "other"
    ),
}


def _order(grouping: str, group: str) -> tuple[int, float, str]:
    """Sort key: numbers numerically, 'unknown' last."""
    if group == UNKNOWN or group.startswith("("):
        return (2, 0.0, group)
    if grouping in ("set point", "speed"):
        return (0, float(group.split()[0]), group)
    if grouping == "bmi":
        return (0, 0.0 if group.startswith("<") else 1.0, group)
    return (0, 0.0, group)


class GroupRow(NamedTuple):
    """One method over one group of sessions."""

    grouping: str
    group: str
    method: str
    n_sessions: int
    """Sessions of the group (completed)."""
    n_scored: int
    """Of them, those where the method ran and levels were labelled."""
    n_correct: int
    n_levels: int
    n_distances: int
    distance_mean_mm: float | None
    distance_std_mm: float | None
    simulated: str

    @property
    def correct_pct(self) -> float | None:
        return 100.0 * self.n_correct / self.n_levels if self.n_levels else None


def group_rows(results: CohortResults) -> list[GroupRow]:
    """Every grouping × group × method of the completed sessions."""
    rows: list[GroupRow] = []
    done = results.completed
    for grouping in GROUPINGS:
        groups: dict[str, list[CohortSession]] = {}
        for s in done:
            groups.setdefault(GROUP_OF[grouping](s), []).append(s)
        for group in sorted(groups, key=lambda g: _order(grouping, g)):
            members = groups[group]
            table = table_iv({m: [s.scores[m] for s in members if m in s.scores] for m in METHODS})
            mark = simulated_mark(members)
            for r in table.rows:
                rows.append(
                    GroupRow(
                        grouping,
                        group,
                        r.method,
                        len(members),
                        r.n_sessions,
                        r.n_correct,
                        r.n_levels,
                        r.n_distances,
                        r.distance_mean_mm,
                        r.distance_std_mm,
                        mark,
                    )
                )
    return rows


# --- rendering -----------------------------------------------------------------------------------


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
    title: str
    headers: tuple[str, ...]
    rows: list[tuple[str, ...]]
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
                cells += [
                    (f"{r.n_correct}/{r.n_levels}{pct}" if r.n_levels else "–") + mark,
                    _distance(r.distance_mean_mm, r.distance_std_mm),
                ]
            label = group
            if results.simulated == "some":  # a mixed cohort: say which groups are simulated
                label += {"yes": " (SIMULATED)", "some": " (partly SIMULATED)"}.get(of_group[0].simulated, "")
            table.append((label, str(of_group[0].n_sessions), *cells))
        sections.append(Section(GROUPING_TITLES[grouping], headers, table))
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
            ("Session", "Subject", "File", "Error"),
            [(s.session_id, s.subject_id, s.path, s.error or "") for s in failures],
            () if failures else ("No session failed.",),
        )
    )
    unscored: list[tuple[str, ...]] = []
    for s in results.completed:
        if not s.labelled:
            unscored.append((s.session_id, "all", "the session has no level labels"))
        for m, reason in s.not_run.items():
            unscored.append((s.session_id, METHOD_NAMES.get(m, m), f"not run: {reason}"))
    if unscored:
        sections.append(Section("Not scored", ("Session", "Method", "Why"), unscored))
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
        return "SIMULATED: every session is simulated (spinefuse.sim), not a recording of a person."
    if mark == "some":
        n = sum(1 for s in results.completed if s.simulated)
        return f"SIMULATED: {n} of {len(results.completed)} sessions are simulated (spinefuse.sim)."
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
        f"BMI groups: the paper's set-point rule (10 N below BMI {BMI_THRESHOLD:g}, 15 N from it)."
    )
    return facts


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def report_markdown(results: CohortResults, rows: Sequence[GroupRow]) -> str:
    lines = [f"# Cohort report: {_cohort_name(results)}", ""]
    banner = _banner(results)
    if banner:
        lines += [f"> **{banner}**", ""]
    lines += [f"- {f}" for f in _facts(results)] + [""]
    for sec in _sections(results, rows):
        lines += [f"## {sec.title}", ""]
        if sec.rows:
            lines.append("| " + " | ".join(sec.headers) + " |")
            lines.append("|" + "---|" * len(sec.headers))
            lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in sec.rows]
            lines.append("")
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
        if sec.rows:
            parts.append("<table><thead><tr>" + "".join(f"<th>{esc(h)}</th>" for h in sec.headers) + "</tr>")
            parts.append("</thead><tbody>")
            for row in sec.rows:
                parts.append("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>")
            parts.append("</tbody></table>")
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

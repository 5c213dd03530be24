"""Cohort tables: the per-session scores of a run (`run.json` + each session's `result.json`), grouped.

For every grouping (all sessions, manifest split, subject, BMI group, force set point, scan speed, and
whether the session ran at the paper's optimal parameters for its subject) and each method (force, US,
fusion): the correctly classified levels summed over the group's sessions and the distance mean ± std
[mm] over every predicted labelled level (`evaluate.levels.table_iv`, population std). BMI groups follow
the paper's set-point rule (`protocol.BMI_THRESHOLD`): below 23 and from 23 kg/m². A method counts on the
sessions where it ran and the session has level labels; failed sessions are listed, never counted.

BMI, set point and speed come from the manifest, completed (never overridden) by the recording's metadata.
The tables cover the sessions of the latest run in the folder (`run.json`). A result.json's method records
are read as report.json's (`report.reader.methods_from_dict`); a result that cannot be read makes its
session a failure, with the file named.

This module computes the numbers (`load_results`, `group_rows`); `cohort.render` lays them out and writes
them (`write_cohort_report`: groups.csv, sessions.csv, failures.csv, report.md and report.html).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from ..errors import ConfigError, SpinefuseError
from ..evaluate.levels import SessionScores, table_iv
from ..fsutil import read_json
from ..levels.scheme import METHODS
from ..protocol import BMI_THRESHOLD, is_optimal
from ..report.reader import methods_from_dict
from .cache import RESULT_FILE
from .run import RUN_KIND, SUMMARY_FILE

GROUPINGS: tuple[str, ...] = ("all", "split", "subject", "bmi", "set point", "speed", "parameters")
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
        doc = read_json(result, what="session result")
        methods = methods_from_dict(doc.get("methods"), result)
    except SpinefuseError:
        base["status"] = "failed"
        base["error"] = f"{result}: result missing or unreadable; run `spinefuse cohort run` again"
        return CohortSession(**base)
    recording = doc.get("recording") or {}
    for key in ("bmi", "force_setpoint_n", "speed_mm_s"):
        if base[key] is None:
            base[key] = _number(recording.get(key))
    base["simulated"] = doc.get("simulated")
    base["labelled"] = bool(doc.get("labelled"))
    scores = {v: m.scores for v, m in methods.items() if m.scores is not None}
    not_run = {v: str(m.reason) for v, m in methods.items() if not m.ran}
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
    """Of them, those with labelled levels where the method ran or abstained as a whole (then every level
    counts as abstained)."""
    n_correct: int
    n_levels: int
    n_distances: int
    distance_mean_mm: float | None
    distance_std_mm: float | None
    simulated: str
    n_abstained: int = 0
    """Labelled levels abstained (not correct; `evaluate.levels`)."""
    n_wrong: int = 0
    n_missed: int = 0
    n_false_positives: int = 0
    """Reported levels that are not labelled."""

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
                        r.n_abstained,
                        r.n_wrong,
                        r.n_missed,
                        r.n_false_positives,
                    )
                )
    return rows

"""The report of the unseen-families study: per-family Table IV, abstention and confidence, the force
convention and signal checks, the claim check, the findings and every session, in Markdown beside its JSON;
every figure and sentence is computed from the outcomes."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from ...evaluate.levels import TableIVRow
from ...levels.scheme import METHOD_NAMES, METHODS
from ...notice import simulated_title
from ...paper import SETPOINT_RULE
from ...table import Table, markdown_table
from ..provenance import Provenance, git_commit
from .claims import claim_markdown
from .outcomes import APPLIED
from .study import SIMULATED_NOTICE, UnseenStudy, abstention_counts, by_method, family_table, findings

NA = "n/a"
"""A cell whose figure the analysis results of this code do not carry."""


def _cell(row: TableIVRow | None) -> tuple[str, str]:
    if row is None:
        return "–", "–"
    dist = (
        "–"
        if row.distance_mean_mm is None
        else f"{row.distance_mean_mm:.2f} ± {row.distance_std_mm or 0.0:.2f}"
    )
    return f"{row.n_correct}/{row.n_levels}", dist


def _na(value: int | None, total: int | None = None) -> str:
    if value is None:
        return NA
    return str(value) if total is None else f"{value}/{total}"


def summary_markdown(study: UnseenStudy) -> str:
    """One row per family: each method's correct/levels and distance [mm] (Table IV's columns)."""
    headers = ["Family", "in training", "sessions"]
    for m in METHODS:
        headers += [f"{METHOD_NAMES[m]} correct", f"{METHOD_NAMES[m]} distance [mm]"]
    table: list[list[str]] = []
    for name, sessions in study.families.items():
        rows = {r.method: r for r in family_table(sessions).rows}
        seen = "yes (held-out subjects)" if name in study.bundle.families else "no"
        cells = [name, seen, str(len(sessions))]
        for m in METHODS:
            cells.extend(_cell(rows.get(METHOD_NAMES[m])))
        table.append(cells)
    return markdown_table(Table.of(headers, table)) + "\n"


def abstention_markdown(study: UnseenStudy) -> str:
    """Per family and method: correct / abstained / wrong / missed, false positives, abstentions (levels
    abstained and how many of those overlapped their label, IoU > 0.5), low confidence, confident wrong."""
    headers = (
        "Family",
        "Method",
        "levels",
        "correct",
        "abstained",
        "wrong",
        "not predicted",
        "false positives",
        "method abstained (sessions)",
        "levels abstained",
        "of them correct",
        "low confidence",
        "confidently wrong",
        "raw argmax correct",
    )
    rows: list[tuple[str | int, ...]] = []
    for name, sessions in study.families.items():
        for m, outs in by_method(sessions).items():
            c = abstention_counts(outs, study.low_confidence)
            rows.append(
                (
                    name,
                    METHOD_NAMES[m],
                    c.levels,
                    c.correct,
                    c.abstained,
                    c.wrong,
                    c.missed,
                    c.false_positives,
                    _na(c.method_abstained_sessions, c.sessions),
                    _na(c.abstained_levels),
                    _na(c.correct_abstained),
                    c.low_confidence,
                    c.confident_wrong,
                    _na(c.raw_correct, c.levels),
                )
            )
    return markdown_table(Table.of(headers, rows)) + "\n"


def signals_markdown(study: UnseenStudy) -> str:
    """Per family: the force convention decided against the simulated sensor's, and the signal checks."""
    headers = (
        "Family",
        "sessions",
        "sensor in the applied convention",
        "decided applied",
        "decided correctly",
        "decision strengths",
        "force not informative",
        "US not informative",
    )
    rows: list[tuple[str | int, ...]] = []
    for name, sessions in study.families.items():
        conv = [s.convention for s in sessions if s.convention is not None]
        truth = sum(1 for c in conv if c.truth == APPLIED)
        decided = [c for c in conv if c.decided is not None]
        carried = bool(sessions) and len(decided) == len(sessions)
        strengths: dict[str, int] = {}
        for c in decided:
            strengths[str(c.strength)] = strengths.get(str(c.strength), 0) + 1
        checks = [s.informative for s in sessions]
        rows.append(
            (
                name,
                len(sessions),
                truth,
                sum(1 for c in decided if c.decided == APPLIED) if carried else NA,
                _na(sum(1 for c in decided if c.correct), len(sessions)) if carried else NA,
                ", ".join(f"{k} {v}" for k, v in sorted(strengths.items())) if carried else NA,
                _not_informative(checks, "force"),
                _not_informative(checks, "us"),
            )
        )
    return markdown_table(Table.of(headers, rows)) + "\n"


def _not_informative(checks: Sequence[dict[str, bool] | None], modality: str) -> str:
    """How many sessions' `modality` failed the signal check; 'n/a' when a result carries no check."""
    if not checks or any(c is None for c in checks):
        return NA
    return str(sum(1 for c in checks if c is not None and c.get(modality) is False))


def sessions_markdown(study: UnseenStudy) -> str:
    """Every session: its conditions and each method's correct levels (or why it did not run)."""
    headers = ["Family", "session", "conditions", *(METHOD_NAMES[m] for m in METHODS)]
    rows: list[list[str]] = []
    for name, sessions in study.families.items():
        for s in sessions:
            cells = [name, s.session_id, s.conditions]
            for m in METHODS:
                o = s.methods.get(m)
                if o is None:
                    cells.append("–")
                elif not o.ran:
                    cells.append("abstained" if o.method_abstained else f"did not run ({o.reason or ''})")
                else:
                    cells.append(f"{o.scores.n_correct}/{o.scores.n_levels}")
            rows.append(cells)
    return markdown_table(Table.of(headers, rows)) + "\n"


def study_markdown(study: UnseenStudy, command: str = "", note: str = "") -> str:
    """The whole report: notice, provenance, summary, abstention, signals, findings, per-family Table IV."""
    b = study.bundle
    s = study.settings
    recipe = ", ".join(f"{k} {v}" for k, v in b.recipe.items() if not isinstance(v, dict)) or "not recorded"
    made_by = f", created by `{b.created_by}`" if b.created_by else ""
    lines = [
        f"# {simulated_title('Unseen randomisation families', True)}\n",
        study_provenance(study, command).markdown(),
        SIMULATED_NOTICE + "\n",
        "## What ran\n",
        f"- Bundle: `{b.root}`, models sha256 `{b.models_sha256}` (weights hashes, architectures and "
        f"signal settings; `fusion.bundle.models_sha256`){made_by}.",
        f"- Trained on: {b.description}. Families: {', '.join(b.families) or 'none'} ({b.families_source}).",
        f"- Training recipe: {recipe}.",
        f"- Test cohort per family: {s.get('subjects')} simulated subjects, Dataset-2-like, one scan each "
        f"at the paper's optimal parameters ({SETPOINT_RULE.text}; {SETPOINT_RULE.optimal_speed_mm_s:g} "
        f"mm/s unless the family draws its own speed), frames {s.get('frame_size')}, cohort seed "
        f"{s.get('seed')} (training seed "
        f"{b.recipe.get('seed', 'not recorded')}); corruptions at the 'paper' rates.",
        "- Scoring: Table IV (IoU > 0.5 and not abstained: correct; an abstained level is not found; "
        "distance over the predicted labelled levels, population std). Low confidence: below "
        f"{study.low_confidence:g}.",
    ]
    if command:
        lines.append(f"- Command: `{command}`")
    if note:
        lines.append(f"- Note: {note}")
    if study.pending():
        lines.append(f"- PARTIAL: not evaluated (yet): {', '.join(study.pending())}.")
    lines += [
        "\n## Table IV per family\n",
        summary_markdown(study),
        "\n## Abstention and confidence\n",
        "'n/a': the analysis result of this code carries no such field. A method that did not run counts its "
        "levels as not predicted.\n",
        abstention_markdown(study),
        "\n## Force convention and signal checks\n",
        signals_markdown(study),
        "\n## Fusion against each single modality\n",
        *claim_markdown(study),
        "\n## Findings (computed from the table above)\n",
        *(f"- {f}" for f in findings(study)),
        "\n## Each family in the paper's Table IV layout\n",
    ]
    for name, sessions in study.families.items():
        desc = study.descriptions.get(name, "")
        lines.append(f"### {name}{' — ' + desc if desc else ''}\n")
        lines.append(family_table(sessions).to_markdown())
    lines += ["## Sessions\n", sessions_markdown(study)]
    return "\n".join(lines) + "\n"


def study_provenance(study: UnseenStudy, command: str) -> Provenance:
    """The results header of the study (`studies.provenance`): the command, this checkout's commit, the
    bundle and its models SHA-256."""
    return Provenance(command, git_commit(), study.bundle.root, study.bundle.models_sha256)


def write_study(
    study: UnseenStudy, md_path: str | Path, command: str = "", note: str = ""
) -> tuple[Path, Path]:
    """Write the report (`md_path`) and its JSON (same name, .json), each whole; returns both paths."""
    md = Path(md_path)
    md.parent.mkdir(parents=True, exist_ok=True)
    js = md.with_suffix(".json")
    doc = {"provenance": study_provenance(study, command).to_dict()} | study.to_dict() | {"note": note}
    for path, content in (
        (md, study_markdown(study, command, note)),
        (js, json.dumps(doc, indent=2, default=str) + "\n"),
    ):
        tmp = path.with_name(f".{path.name}.partial")
        tmp.write_text(content)
        os.replace(tmp, path)
    return md, js


__all__ = [
    "NA",
    "abstention_markdown",
    "sessions_markdown",
    "signals_markdown",
    "study_markdown",
    "study_provenance",
    "summary_markdown",
    "write_study",
]

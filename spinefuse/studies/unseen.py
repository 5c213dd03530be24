"""A model bundle on randomisation families its training never used: Table IV per family, SIMULATED.

For each family (`spinefuse.sim.families`) a small held-out cohort is simulated (Dataset-2-like: one scan
per subject at the paper's optimal parameters, `protocol.is_optimal`), every session is analysed with the
bundle (`analyze.analyze_session`) and scored against its labels as Table IV scores (`evaluate.levels`):
levels correctly classified (IoU > 0.5) out of the labelled ones, distance mean ± std [mm] over the
predicted labelled levels. A method that did not run, or abstained as a whole, counts its session's
labelled levels as not predicted.

Beside Table IV, per family and method, whatever the analysis result carries about knowing when it does not
know, each read with `getattr` so that a result without the field is reported as not available ('n/a'),
never as zero:

* `MethodResult.abstained` — the method declined the session (its signal carried no vertebral pattern);
* `LevelResult.abstained` — a reported level whose calibrated confidence is below the threshold;
* `MethodResult.raw_scores` — the scores of the raw per-sample argmax, before constrained decoding;
* `signals.force.convention` — the force sign convention decided for the recording (against the truth the
  simulator recorded, `extra.randomisation.contact.reports`);
* `Analysis.signal_quality` — the vertebral-pattern check of each signal.

`LevelResult.confidence` is always there: a reported labelled level is **low-confidence** below
`low_confidence` (default 0.5), and **confidently wrong** when it is not correct, not abstained and at or
above that confidence.

Every figure and sentence of the report is computed from the outcomes; nothing is written in advance.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from ..errors import ConfigError
from ..evaluate.compare import CompareConfig, PairedComparison, adjust_claims, fusion_claim
from ..evaluate.levels import LevelScore, SessionScores, TableIV, TableIVRow, missed_scores, table_iv
from ..fsutil import CacheStamp, cached
from ..io.session import Labels
from ..levels.scheme import CORRECT_IOU, METHOD_NAMES, METHODS
from ..log import logger
from ..notice import UNSEEN_STUDY_NOTICE, simulated_title
from ..paper import SETPOINT_RULE
from ..progress import StageProgress
from ..table import Table, markdown_table
from .provenance import Provenance, git_commit

if TYPE_CHECKING:
    from ..sim.cohort import SessionPlan
    from ..sim.families import Family
    from ..sim.session import SimulationConfig

NA = "n/a"
SIMULATED_NOTICE = UNSEEN_STUDY_NOTICE
"""The study's notice (`notice.UNSEEN_STUDY_NOTICE`)."""
APPLIED, REACTION = "applied", "reaction"


# ------------------------------------------------------------------------------------------------ records
class LevelOutcome(NamedTuple):
    """One labelled level of one method on one session: its score and what the method said about it.

    `abstained`: None when the result carries no per-level abstention flag; `confidence`: None when the
    level was not reported."""

    score: LevelScore
    confidence: float | None
    abstained: bool | None

    @property
    def reported(self) -> bool:
        return self.score.predicted_mm is not None


@dataclass(frozen=True)
class MethodOutcome:
    """One method on one session. `scores` always covers every labelled level (not predicted when the
    method did not run). `method_abstained` and `raw_scores` are None where the result carries no such
    field; `reason` says why a method did not run."""

    method: str
    scores: SessionScores
    levels: tuple[LevelOutcome, ...]
    ran: bool
    reason: str | None = None
    method_abstained: bool | None = None
    level_flags: bool = False
    """Whether the result carries a per-level abstention flag."""
    raw_scores: SessionScores | None = None
    inputs_removed: tuple[str, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "ran": self.ran,
            "reason": self.reason,
            "method_abstained": self.method_abstained,
            "level_flags": self.level_flags,
            "inputs_removed": None if self.inputs_removed is None else list(self.inputs_removed),
            "scores": self.scores.to_dict(),
            "raw_scores": None if self.raw_scores is None else self.raw_scores.to_dict(),
            "levels": [
                {"level": lv.score.level, "confidence": lv.confidence, "abstained": lv.abstained}
                for lv in self.levels
            ],
        }


class ConventionOutcome(NamedTuple):
    """The force convention decided for a session against the one its simulated sensor used."""

    truth: str | None
    decided: str | None
    """None when the analysis result carries no decision."""
    strength: str | None = None
    source: str | None = None

    @property
    def correct(self) -> bool | None:
        return None if self.truth is None or self.decided is None else self.truth == self.decided


@dataclass(frozen=True)
class SessionOutcome:
    """One session of one family: its conditions and the outcome of each method."""

    family: str
    session_id: str
    conditions: str
    methods: dict[str, MethodOutcome]
    convention: ConventionOutcome | None = None
    informative: dict[str, bool] | None = None
    """Per modality ('force', 'us'): whether its signal passed the vertebral-pattern check; None when the
    result carries no check."""
    warnings: tuple[str, ...] = ()
    analysis_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "family": self.family,
            "session_id": self.session_id,
            "conditions": self.conditions,
            "methods": {m: o.to_dict() for m, o in self.methods.items()},
            "convention": None if self.convention is None else self.convention._asdict(),
            "informative": self.informative,
            "warnings": list(self.warnings),
            "analysis_s": self.analysis_s,
        }


def _flag(value: Any) -> bool | None:
    return None if value is None else bool(value)


def method_outcome(result: Any, labels: Labels, session: str = "") -> MethodOutcome:
    """The outcome of one `analyze.MethodResult` (read with getattr: fields it lacks are 'n/a')."""
    method = str(result.variant)
    ran = bool(getattr(result, "ran", False))
    scores = getattr(result, "scores", None)  # a method that abstained as a whole: every level abstained
    if scores is None:
        scores = missed_scores(labels, session)
    reported = {lv.level: lv for lv in getattr(result, "levels", ())}
    level_flags = bool(reported) and all(
        getattr(lv, "abstained", None) is not None for lv in reported.values()
    )
    if not reported:
        from ..results import LevelResult

        level_flags = "abstained" in LevelResult._fields
    levels = []
    for score in scores.levels:
        lv = reported.get(score.level) if score.predicted_mm is not None else None
        confidence = None if lv is None else float(lv.confidence)
        abstained = None if lv is None or not level_flags else bool(lv.abstained)
        levels.append(LevelOutcome(score, confidence, abstained))
    removed = getattr(result, "inputs_removed", None)
    return MethodOutcome(
        method=method,
        scores=scores,
        levels=tuple(levels),
        ran=ran,
        reason=getattr(result, "reason", None),
        method_abstained=_flag(getattr(result, "abstained", None)),
        level_flags=level_flags,
        raw_scores=getattr(result, "raw_scores", None) if ran else None,
        inputs_removed=None if removed is None else tuple(str(r) for r in removed),
    )


def _sub(doc: Mapping[str, Any], key: str) -> dict[str, Any]:
    """`doc[key]` when it is a dict, else an empty one."""
    value = doc.get(key)
    return value if isinstance(value, dict) else {}


def true_convention(metadata: Mapping[str, Any]) -> str | None:
    """The along-spine force convention a simulated session was written in: 'applied' when its sensor
    reports the probe's force on the tissue, 'reaction' otherwise; None for a recording not simulated."""
    if not metadata.get("simulated"):
        return None
    from ..sim.session import SensorConfig

    contact = _sub(_sub(_sub(metadata, "extra"), "randomisation"), "contact")
    reports = contact.get("reports", SensorConfig().reports)
    return APPLIED if reports == "on_tissue" else REACTION


def describe_randomisation(metadata: Mapping[str, Any]) -> str:
    """One line on what a family drew for the session (sensor, scan, image), from `extra.randomisation`."""
    record = _sub(_sub(metadata, "extra"), "randomisation")
    if not record:
        return ""
    parts: list[str] = []
    contact = _sub(record, "contact")
    if contact.get("reports") == "on_tissue":
        parts.append("sensor reports force on tissue")
    if isinstance(contact.get("sensor_yaw_deg"), int | float):
        parts.append(f"sensor yaw {contact['sensor_yaw_deg']:.0f}°")
    scan = _sub(record, "scan")  # its speed is the session's own, given by describe_conditions
    parts.extend(str(p) for p in scan.get("partial") or ())
    if scan.get("pauses"):
        parts.append(f"{len(scan['pauses'])} pause(s)")
    if scan.get("reversals"):
        parts.append(f"{len(scan['reversals'])} reversal(s)")
    image = _sub(record, "image")
    if image.get("appearance") == "phantom":
        parts.append("phantom")
    if image.get("jpeg_quality") is not None:
        parts.append(f"JPEG q{image['jpeg_quality']}")
    if image.get("overlay"):
        parts.append("overlay")
    if image.get("image_box") and list(image["image_box"]) != [0.0, 0.0, 1.0, 1.0]:
        parts.append("letterboxed")
    return ", ".join(parts)


def session_outcome(
    analysis: Any, family: str, conditions: str = "", analysis_s: float | None = None
) -> SessionOutcome:
    """The outcome of one `analyze.Analysis` of a labelled session of `family`."""
    labels = analysis.labels
    if labels is None:
        raise ConfigError(f"{analysis.source}: the session has no level labels to score against")
    session_id = str(analysis.session.get("metadata", {}).get("session_id") or Path(analysis.source).stem)
    in_bundle = (analysis.models or {}).get("localisers") or {}
    methods: dict[str, MethodOutcome] = {  # a method without a localiser in the bundle is left out
        m: method_outcome(analysis.methods[m], labels, session_id)
        for m in METHODS
        if m in analysis.methods and m in in_bundle
    }
    metadata = analysis.session.get("metadata") or {}
    force = getattr(analysis.signals, "force", None)
    decision = getattr(force, "convention", None) if force is not None else None
    convention = ConventionOutcome(
        true_convention(metadata),
        None if decision is None else str(decision.decision),
        None if decision is None else str(getattr(decision, "strength", "")) or None,
        None if decision is None else str(getattr(decision, "source", "")) or None,
    )
    quality = getattr(analysis, "signal_quality", None)
    informative = None if quality is None else {m: bool(q.informative) for m, q in quality.items()}
    return SessionOutcome(
        family,
        session_id,
        conditions,
        methods,
        convention,
        informative,
        tuple(getattr(analysis, "warnings", ())),
        analysis_s,
    )


# ------------------------------------------------------------------------------------------------ tables
@dataclass(frozen=True)
class AbstentionCounts:
    """Per family and method, over its labelled levels. Fields that are None were not carried by the
    analysis results ('n/a')."""

    sessions: int
    levels: int
    correct: int
    """Reported, not abstained, IoU > 0.5."""
    wrong: int
    """Reported, not abstained, IoU ≤ 0.5."""
    missed: int
    """Not reported (including the levels of a method that did not run)."""
    abstained: int
    """Abstained levels, and every level of a session the method abstained on as a whole."""
    false_positives: int
    """Reported levels (not abstained) that the session's labels do not contain."""
    method_abstained_sessions: int | None
    abstained_levels: int | None
    correct_abstained: int | None
    low_confidence: int
    confident_wrong: int
    raw_correct: int | None
    not_run_sessions: int

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def abstention_counts(outcomes: Sequence[MethodOutcome], low_confidence: float = 0.5) -> AbstentionCounts:
    """Counts over one method's outcomes (one per session); see `AbstentionCounts`."""
    levels = [lv for o in outcomes for lv in o.levels]
    flagged = [o for o in outcomes if o.ran and o.level_flags]
    has_level_flags = bool(outcomes) and all(o.level_flags for o in outcomes if o.ran) and bool(flagged)
    has_method_flag = bool(outcomes) and all(o.method_abstained is not None for o in outcomes)
    has_raw = (
        bool(outcomes)
        and all(o.raw_scores is not None for o in outcomes if o.ran)
        and any(o.ran for o in outcomes)
    )
    low = [
        lv for lv in levels if lv.reported and lv.confidence is not None and lv.confidence < low_confidence
    ]
    confident_wrong = [
        lv
        for lv in levels
        if lv.score.status == "wrong" and lv.confidence is not None and lv.confidence >= low_confidence
    ]
    raw_correct = None
    if has_raw:
        raw_correct = sum(o.raw_scores.n_correct for o in outcomes if o.raw_scores is not None)
    return AbstentionCounts(
        sessions=len(outcomes),
        levels=len(levels),
        correct=sum(1 for lv in levels if lv.score.status == "correct"),
        wrong=sum(1 for lv in levels if lv.score.status == "wrong"),
        missed=sum(1 for lv in levels if lv.score.status == "missed"),
        abstained=sum(1 for lv in levels if lv.score.status == "abstained"),
        false_positives=sum(o.scores.n_false_positives for o in outcomes),
        method_abstained_sessions=sum(1 for o in outcomes if o.method_abstained) if has_method_flag else None,
        abstained_levels=sum(1 for lv in levels if lv.abstained) if has_level_flags else None,
        correct_abstained=sum(1 for lv in levels if lv.abstained and lv.score.iou > CORRECT_IOU)
        if has_level_flags
        else None,
        low_confidence=len(low),
        confident_wrong=len(confident_wrong),
        raw_correct=raw_correct,
        not_run_sessions=sum(1 for o in outcomes if not o.ran),
    )


def by_method(sessions: Iterable[SessionOutcome]) -> dict[str, list[MethodOutcome]]:
    """Each method's outcomes over `sessions`, in Table IV's method order."""
    out: dict[str, list[MethodOutcome]] = {}
    for s in sessions:
        for m in METHODS:
            if m in s.methods:
                out.setdefault(m, []).append(s.methods[m])
    return out


def family_table(sessions: Sequence[SessionOutcome], *, ddof: int = 0) -> TableIV:
    """Table IV of one family's sessions (methods that did not run count their levels as not predicted)."""
    return table_iv(
        {METHOD_NAMES[m]: [o.scores for o in outs] for m, outs in by_method(sessions).items()}, ddof=ddof
    )


@dataclass(frozen=True)
class BundleInfo:
    """What the report says of the bundle: where, its models' hash, what it was trained on."""

    root: str
    models_sha256: str
    description: str
    families: tuple[str, ...]
    families_source: str
    recipe: dict[str, Any] = field(default_factory=dict)
    created_by: str = ""

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__) | {"families": list(self.families)}


def _find_families(doc: Any) -> list[str]:
    """Family names recorded anywhere in a training record (keys 'family' or 'families')."""
    found: list[str] = []
    if isinstance(doc, dict):
        for key, value in doc.items():
            if key in ("family", "families", "train_families"):
                values = value if isinstance(value, list | tuple) else [value]
                for v in values:
                    name = v.get("name") if isinstance(v, dict) else v
                    if isinstance(name, str) and name not in found:
                        found.append(name)
            else:
                found += [f for f in _find_families(value) if f not in found]
    elif isinstance(doc, list):
        for value in doc:
            found += [f for f in _find_families(value) if f not in found]
    return found


def bundle_info(bundle: Any) -> BundleInfo:
    """The provenance of a loaded `fusion.bundle.ModelBundle` for the report. The families it was trained
    on come from its training record; a record that names none is the unrandomised simulator ('paper'),
    which is what a recipe without a family simulates."""
    from ..cohort.cache import models_sha256

    record = bundle.info.trained_on
    families = [] if record is None else _find_families(record.to_dict())
    source = "the bundle's training record"
    if not families:
        families = ["paper"] if record is not None and record.simulated else []
        source = (
            "the training record names no family: a simulated recipe without one uses the unrandomised "
            "simulator ('paper')"
            if families
            else "the training record names no family and is not simulated"
        )
    recipe = {} if record is None else dict(record.recipe)
    return BundleInfo(
        root=str(bundle.root),
        models_sha256=models_sha256(bundle.describe()),
        description=(record.description if record is not None else None) or "not recorded",
        families=tuple(families),
        families_source=source,
        recipe=recipe,
        created_by=bundle.info.created_by or "",
    )


@dataclass(frozen=True)
class UnseenStudy:
    """Every session outcome per family, with what ran."""

    families: dict[str, list[SessionOutcome]]
    bundle: BundleInfo
    settings: dict[str, Any]
    descriptions: dict[str, str] = field(default_factory=dict)
    low_confidence: float = 0.5
    planned: tuple[str, ...] = ()
    """The families the run set out to evaluate (those missing from `families` are not done yet)."""

    def pending(self) -> list[str]:
        """Planned families not evaluated (yet)."""
        return [f for f in self.planned if f not in self.families]

    def unseen(self) -> list[str]:
        """The evaluated families not in the bundle's training."""
        return [f for f in self.families if f not in self.bundle.families]

    def to_dict(self) -> dict[str, Any]:
        return {
            "simulated": True,
            "notice": SIMULATED_NOTICE,
            "bundle": self.bundle.to_dict(),
            "settings": self.settings,
            "low_confidence": self.low_confidence,
            "pending_families": self.pending(),
            "families": {
                name: {
                    "description": self.descriptions.get(name, ""),
                    "in_training": name in self.bundle.families,
                    "table_iv": family_table(sessions).to_dict(),
                    "abstention": {
                        m: abstention_counts(outs, self.low_confidence).to_dict()
                        for m, outs in by_method(sessions).items()
                    },
                    "sessions": [s.to_dict() for s in sessions],
                }
                for name, sessions in self.families.items()
            },
            "findings": findings(self),
        }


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


def _pct(a: int, b: int) -> str:
    return f"{a}/{b} ({100.0 * a / b:.0f} %)" if b else f"{a}/{b}"


def findings(study: UnseenStudy) -> list[str]:
    """Sentences computed from the outcomes (nothing is written before the data is in)."""
    out: list[str] = []
    unseen = study.unseen()
    seen = [f for f in study.families if f not in unseen]

    def totals(names: Sequence[str]) -> dict[str, tuple[int, int]]:
        per = by_method([s for f in names for s in study.families[f]])
        return {
            m: (sum(o.scores.n_correct for o in v), sum(o.scores.n_levels for o in v)) for m, v in per.items()
        }

    if seen:
        t = totals(seen)
        out.append(
            f"On the family the bundle was trained on ({', '.join(seen)}; held-out subjects): "
            + ", ".join(f"{METHOD_NAMES[m]} {_pct(*v)}" for m, v in t.items())
            + " levels correctly classified."
        )
    if unseen:
        t = totals(unseen)
        out.append(
            f"On the {len(unseen)} {'family' if len(unseen) == 1 else 'families'} its training never used: "
            + ", ".join(f"{METHOD_NAMES[m]} {_pct(*v)}" for m, v in t.items())
            + " levels correctly classified."
        )
        if seen:
            ref = totals(seen)
            for m, (c, n) in t.items():
                if m not in ref or not n or not ref[m][1]:
                    continue
                change = 100.0 * (c / n - ref[m][0] / ref[m][1])
                if abs(change) < 0.5:
                    out.append(
                        f"{METHOD_NAMES[m]}: the same share on the unseen families as on the trained one."
                    )
                else:
                    word = "higher" if change > 0 else "lower"
                    out.append(
                        f"{METHOD_NAMES[m]}: {abs(change):.0f} percentage points {word} on the unseen "
                        "families than on the trained one."
                    )
    for name, sessions in study.families.items():
        per = by_method(sessions)
        counts = {m: sum(o.scores.n_correct for o in v) for m, v in per.items()}
        if len(counts) < 2:  # nothing to compare
            continue
        best = max(counts.values())
        winners = [METHOD_NAMES[m] for m, c in counts.items() if c == best]
        n = max(sum(o.scores.n_levels for o in v) for v in per.values())
        who = winners[0] if len(winners) == 1 else "tie between " + " and ".join(winners)
        worst = min(counts, key=lambda m: counts[m])
        out.append(
            f"{name}: most levels correct: {who} ({best}/{n}); fewest: {METHOD_NAMES[worst]} "
            f"({counts[worst]}/{n})."
        )
    wrong = {
        m: abstention_counts(outs, study.low_confidence).confident_wrong
        for m, outs in by_method([s for f in unseen for s in study.families[f]]).items()
    }
    if wrong:
        out.append(
            f"Confidently wrong levels (reported, not abstained, confidence ≥ {study.low_confidence:g}, "
            "IoU ≤ 0.5) on the unseen families: "
            + ", ".join(f"{METHOD_NAMES[m]} {v}" for m, v in wrong.items())
            + "."
        )
    return out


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
        f"signal settings; `cohort.cache.models_sha256`){made_by}.",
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


def study_claims(
    study: UnseenStudy, config: CompareConfig | None = None
) -> dict[str, tuple[list[PairedComparison], str]]:
    """Per family, fusion against force and against US over its sessions (one per subject: the subject is
    the unit), Holm-adjusted over every comparison of the study (`evaluate.compare`)."""
    config = config or CompareConfig()
    raw: dict[str, list[PairedComparison]] = {}
    for name, sessions in study.families.items():
        if not all(m in s.methods for s in sessions for m in METHODS):
            continue
        rows = {
            METHOD_NAMES[m]: [replace(s.methods[m].scores, session=s.session_id) for s in sessions]
            for m in METHODS
        }
        subjects = {s.session_id: s.session_id for s in sessions}
        raw[name] = fusion_claim(rows, subjects=subjects, config=config, adjust=False)[0]
    planned = 2 * len(study.planned) if study.planned else None  # a partial study is adjusted for all
    return adjust_claims(raw, family_size=max(planned or 0, 2 * len(raw)) or None)


def claim_markdown(study: UnseenStudy) -> list[str]:
    """The claim check of every family: a table of verdicts and the sentences behind them."""
    claims = study_claims(study)
    if not claims:
        return ["No family has all three methods.\n"]
    n = sum(len(pairs) for pairs, _ in claims.values())
    rows = []
    sentences = []
    for name, (pairs, conclusion) in claims.items():
        cells = [
            f"{p.verdict} ({p.difference:+d} levels, {p.n_subjects} subjects, Holm p = {p.p_verdict:.2g})"
            for p in pairs
        ]
        rows.append((name, *cells, conclusion))
        sentences += [f"- {name}: {p.sentence()}" for p in pairs]
    table = Table.of(("Family", "Fusion vs Force", "Fusion vs US", "Conclusion"), rows)
    return [
        "Each family's sessions are one per subject; the comparison is over subjects (exact sign-flip "
        "permutation test of the per-subject differences in levels correct, bootstrap over subjects, "
        f"'insufficient data' below {CompareConfig().min_subjects} subjects), Holm-adjusted over the {n} "
        "comparisons of this study (`spinefuse.evaluate.compare`).\n",
        markdown_table(table) + "\n",
        *sentences,
        "",
    ]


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


# ------------------------------------------------------------------------------------------------ running
def optimal_plans(family: str, seed: int, subjects: int) -> list[Any]:
    """The sessions of a Dataset-2-like cohort of `family` with `subjects` subjects at the paper's optimal
    parameters: one per subject (its BMI's set point, 20 mm/s). Seeds and subjects are those of the full
    cohort (`sim.cohort.plan_cohort`), so a session is the one `simulate_family_cohort` would write."""
    from ..protocol import HIGH_SETPOINT_N, LOW_SETPOINT_N, OPTIMAL_SPEED_MM_S, is_optimal
    from ..sim import get_family
    from ..sim.cohort import CohortSpec, plan_cohort

    if subjects < 1:
        raise ConfigError(f"the test cohort needs at least one subject, not {subjects}")
    fam = get_family(family)
    spec = CohortSpec(
        datasets=(2,),
        subjects={2: subjects},
        setpoints_n=(LOW_SETPOINT_N, HIGH_SETPOINT_N),
        speeds_mm_s=(OPTIMAL_SPEED_MM_S,),
    )
    plans = plan_cohort(spec, seed, *((None, None) if fam.draws_nothing else (fam.anatomy, fam.seed_salt)))
    return [p for p in plans if is_optimal(p.subject.bmi, p.protocol.force_setpoint_n, p.protocol.speed_mm_s)]


@dataclass(frozen=True)
class UnseenConfig:
    """Settings of the study (recorded in the report)."""

    families: tuple[str, ...] = ()
    """Families to evaluate; empty: every family (`sim.list_families()`)."""
    subjects: int = 3
    seed: int = 1000
    frame_size: tuple[int, int] = (128, 96)
    low_confidence: float = 0.5

    def to_dict(self) -> dict[str, Any]:
        return {
            "families": list(self.families),
            "subjects": self.subjects,
            "seed": self.seed,
            "frame_size": list(self.frame_size),
            "low_confidence": self.low_confidence,
        }


def recording_parts(plan: SessionPlan, base: SimulationConfig, family: Family) -> dict[str, Any]:
    """What a simulated recording of the study is made from (its cache key): the planned session (subject,
    protocol, session seed: how the cohort seed and subject count act on it), the simulation settings
    (frame size, corruptions) and the family's ranges."""
    from .. import __version__

    return {
        "what": "unseen-study recording",
        "plan": plan,
        "simulation": base,
        "family": family.describe(),
        "randomised": not family.draws_nothing,
        "spinefuse": __version__,
    }


def _recording(plan: SessionPlan, out: Path, base: SimulationConfig, family: Family) -> Path:
    """The recording of `plan` under `out`: reused when its cache key (`recording_parts`, beside it) matches,
    simulated (again) otherwise."""
    from ..sim.cohort import run_plan

    path = out / plan.relative_path

    def simulate() -> Path:
        run_plan(plan, out, base, None if family.draws_nothing else family)
        return path

    stamp = CacheStamp(path, recording_parts(plan, base, family))
    return cached(stamp, simulate, lambda: path, what=f"{family.name} {plan.session_id}")


def run_unseen_study(
    bundle_dir: str | Path,
    config: UnseenConfig | None = None,
    *,
    work_dir: str | Path | None = None,
    progress: StageProgress | None = None,
    on_family: Callable[[UnseenStudy], object] | None = None,
) -> UnseenStudy:
    """Simulate each family's held-out cohort into `work_dir` (a temporary folder when None), analyse every
    session with the bundle in `bundle_dir` (no reliance passes) and collect the outcomes.

    `on_family` is called with the study so far after each family (e.g. to write the report as it grows).
    Refuses a cohort seed equal to the bundle's training seed for a family the bundle was trained on (its
    subjects would be the training subjects)."""
    from ..analyze import AnalyzeOptions, analyze_session
    from ..fusion.bundle import load_bundle
    from ..sim import get_family, list_families
    from ..sim.corruptions import CorruptionRates
    from ..sim.session import SimulationConfig
    from .fusion import describe_conditions

    config = config or UnseenConfig()
    families = config.families or list_families()
    for name in families:
        get_family(name)  # unknown names fail before anything runs
    bundle = load_bundle(bundle_dir)
    info = bundle_info(bundle)
    train_seed = info.recipe.get("seed")
    clash = [f for f in families if f in info.families and get_family(f).draws_nothing]
    if clash and train_seed == config.seed:
        raise ConfigError(
            f"cohort seed {config.seed} is the bundle's training seed: family {clash[0]!r} would test on the "
            "training subjects; choose another --seed"
        )
    base = SimulationConfig(frame_size=config.frame_size, corruptions=CorruptionRates.preset("paper"))
    options = AnalyzeOptions(reliance=False)
    results: dict[str, list[SessionOutcome]] = {}

    def study() -> UnseenStudy:
        return UnseenStudy(
            families=dict(results),
            bundle=info,
            settings=config.to_dict() | {"analyze": options.to_dict()},
            descriptions={name: get_family(name).description for name in families},
            low_confidence=config.low_confidence,
            planned=tuple(families),
        )

    with tempfile.TemporaryDirectory(prefix="spinefuse-unseen-") as tmp:
        root = Path(work_dir) if work_dir is not None else Path(tmp)
        for k, name in enumerate(families):
            fam = get_family(name)
            plans = optimal_plans(name, config.seed, config.subjects)
            out = root / name
            outcomes: list[SessionOutcome] = []
            for i, plan in enumerate(plans):
                if progress:
                    progress(f"{name}: simulating and analysing", i, len(plans))
                path = _recording(plan, out, base, fam)
                start = time.perf_counter()
                analysis = analyze_session(path, bundle, options)
                elapsed = time.perf_counter() - start
                metadata = analysis.session.get("metadata") or {}
                conditions = ", ".join(
                    c for c in (describe_conditions(metadata), describe_randomisation(metadata)) if c
                )
                outcomes.append(session_outcome(analysis, name, conditions, round(elapsed, 2)))
                logger.info("%s %s analysed in %.1f s", name, plan.session_id, elapsed)
            results[name] = outcomes
            if progress:
                progress(f"{name}: done", k + 1, len(families))
            if on_family:
                on_family(study())
    return study()


__all__ = [
    "SIMULATED_NOTICE",
    "AbstentionCounts",
    "BundleInfo",
    "ConventionOutcome",
    "LevelOutcome",
    "MethodOutcome",
    "SessionOutcome",
    "UnseenConfig",
    "UnseenStudy",
    "abstention_counts",
    "bundle_info",
    "by_method",
    "describe_randomisation",
    "family_table",
    "findings",
    "method_outcome",
    "missed_scores",
    "optimal_plans",
    "run_unseen_study",
    "session_outcome",
    "study_markdown",
    "true_convention",
    "write_study",
]

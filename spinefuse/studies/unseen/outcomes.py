"""One analysed session of the unseen-families study: what each method said of each labelled level, read from
the analysis result with `getattr` (a field the result lacks is 'n/a', never zero), the force convention
decided against the simulated sensor's and what the family drew for the session."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

from ...config import Config
from ...errors import ConfigError
from ...evaluate.levels import LevelScore, SessionScores, missed_scores
from ...io.session import Labels
from ...levels.scheme import METHODS

APPLIED, REACTION = "applied", "reaction"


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
class SessionOutcome(Config):
    """One session of one family: its conditions and the outcome of each method (recorded with tuples as
    lists)."""

    DICT_LISTS: ClassVar[bool] = True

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


def _flag(value: Any) -> bool | None:
    return None if value is None else bool(value)


def method_outcome(result: Any, labels: Labels, session: str = "") -> MethodOutcome:
    """The outcome of one `results.MethodResult` (read with getattr: fields it lacks are 'n/a')."""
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
        from ...results import LevelResult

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
    from ...sim.session import SensorConfig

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
    """The outcome of one `results.Analysis` of a labelled session of `family`."""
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


__all__ = [
    "APPLIED",
    "REACTION",
    "ConventionOutcome",
    "LevelOutcome",
    "MethodOutcome",
    "SessionOutcome",
    "describe_randomisation",
    "method_outcome",
    "session_outcome",
    "true_convention",
]

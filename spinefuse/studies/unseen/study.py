"""The unseen-families study as a record: every session outcome per family with the bundle's provenance, the
abstention and confidence counts per family and method, and the findings computed from them."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from ...config import Config
from ...evaluate.levels import TableIV, table_iv
from ...levels.scheme import CORRECT_IOU, METHOD_NAMES, METHODS
from ...notice import UNSEEN_STUDY_NOTICE
from .outcomes import MethodOutcome, SessionOutcome

SIMULATED_NOTICE = UNSEEN_STUDY_NOTICE
"""The study's notice (`notice.UNSEEN_STUDY_NOTICE`)."""


@dataclass(frozen=True)
class AbstentionCounts(Config):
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
class BundleInfo(Config):
    """What the report says of the bundle: where, its models' hash, what it was trained on (recorded with
    tuples as lists)."""

    DICT_LISTS: ClassVar[bool] = True

    root: str
    models_sha256: str
    description: str
    families: tuple[str, ...]
    families_source: str
    recipe: dict[str, Any] = field(default_factory=dict)
    created_by: str = ""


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
    from ...fusion.bundle import models_sha256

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

    def correctly_classified(where: str, names: Sequence[str]) -> str:
        shares = ", ".join(f"{METHOD_NAMES[m]} {_pct(*v)}" for m, v in totals(names).items())
        return f"On {where}: {shares} levels correctly classified."

    if seen:
        out.append(
            correctly_classified(
                f"the family the bundle was trained on ({', '.join(seen)}; held-out subjects)", seen
            )
        )
    if unseen:
        t = totals(unseen)
        kind = "family" if len(unseen) == 1 else "families"
        out.append(correctly_classified(f"the {len(unseen)} {kind} its training never used", unseen))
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


__all__ = [
    "SIMULATED_NOTICE",
    "AbstentionCounts",
    "BundleInfo",
    "UnseenStudy",
    "abstention_counts",
    "bundle_info",
    "by_method",
    "family_table",
    "findings",
]

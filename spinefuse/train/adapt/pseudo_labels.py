"""Force pseudo-labels (`train.adapt`, steps 1 and 2): each recording through `analyze` with the source
bundle, its force levels as labels where the force-only localiser is confident (else the reason it is left
out), and the split of the pseudo-labelled recordings into those that adapt and those that validate."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ...analyze import analyze_session
from ...arrays import FloatArray
from ...errors import SpinefuseError
from ...evaluate.levels import score_levels
from ...fusion.bundle import ModelBundle
from ...io import Labels, open_session
from ...io.session import LevelSegment
from ...levels.scheme import Method
from ...progress import StageProgress
from ...results import MethodResult
from ..heldout import PIPELINE_OPTIONS
from .config import AdaptConfig


@dataclass(frozen=True)
class PseudoLabelled:
    """One recording after the source bundle's analysis: its force levels as pseudo-labels, or why not."""

    path: str
    session_id: str
    subject_id: str
    simulated: bool
    levels: tuple[tuple[str, float, float, float], ...] = ()
    """(level, start_mm, end_mm, confidence) of every level the force-only localiser found."""
    reason: str | None = None
    """Why the recording gives no pseudo-labels; None when it does."""
    force_check: dict[str, Any] | None = None
    """The force signal's vertebral-pattern check (`signals.quality.SignalQuality.to_dict()`)."""
    us_check_passed: bool = False
    """The source bundle's US signal passed its check on this recording."""
    us_agreeing: int = 0
    """Levels the source bundle's US-only localiser found in agreement with the pseudo-labels."""
    fusion_agreeing: int = 0
    """Levels the source bundle's fusion found in agreement with the pseudo-labels."""
    own_labels: dict[str, int] | None = None
    """When the recording carries level labels (never used): {'levels', 'force_correct'}."""

    @property
    def usable(self) -> bool:
        return self.reason is None

    def labels(self) -> Labels:
        """The pseudo-labels: the force levels' extents along the scan [mm]."""
        return Labels(
            levels=tuple(LevelSegment(name, start_mm=a, end_mm=b) for name, a, b, _ in self.levels),
            source=f"{self.path} (force pseudo-labels)",
        )

    def to_dict(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["levels"] = [
            {"level": n, "start_mm": a, "end_mm": b, "confidence": c} for n, a, b, c in self.levels
        ]
        return doc

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> PseudoLabelled:
        levels = tuple(
            (str(lv["level"]), float(lv["start_mm"]), float(lv["end_mm"]), float(lv["confidence"]))
            for lv in doc.get("levels", [])
        )
        fields: dict[str, Any] = dict(doc) | {"levels": levels}
        return cls(**fields)


def levels_agreeing(
    methods: Mapping[Method, MethodResult],
    method: Method,
    labels: Labels,
    positions_mm: FloatArray,
) -> int:
    """Levels of `labels` that `methods[method]` found (not abstained) with IoU > 0.5 (`evaluate.levels`);
    0 when the analysis has no such method."""
    if method not in methods:
        return 0
    loc = methods[method].localisation
    if loc is None or len(loc.classes) != len(positions_mm):
        return 0
    declined = [name for name, est in loc.levels.items() if est.abstained]
    return sum(s.correct for s in score_levels(loc.classes, positions_mm, labels, abstained=declined))


def pseudo_label(path: Path, bundle: ModelBundle, config: AdaptConfig, session_id: str) -> PseudoLabelled:
    """`path` through `analyze` with `bundle`: its force levels when the force localiser is confident
    (`train.adapt`, step 1), else the reason it is not."""
    try:
        session = open_session(path)
        meta = session.metadata if isinstance(session.metadata, dict) else {}
        subject = str(meta.get("subject_id") or session_id)
        simulated = bool(meta.get("simulated", False))
        analysis = analyze_session(path, bundle, PIPELINE_OPTIONS)
    except SpinefuseError as exc:
        return PseudoLabelled(str(path), session_id, session_id, False, reason=f"not analysed: {exc}")
    base = PseudoLabelled(str(path), session_id, subject, simulated)
    quality = analysis.signal_quality.get("force")
    force = analysis.methods.get("force")
    us_quality = analysis.signal_quality.get("us")
    base = replace(
        base,
        force_check=None if quality is None else quality.to_dict(),
        us_check_passed=bool(us_quality is not None and us_quality.informative),
    )
    if quality is None or force is None:
        why = analysis.signals.missing.get("force") or "no force signal"
        return replace(base, reason=f"no force signal ({why})")
    if not quality.informative:
        return replace(base, reason=f"force signal check failed: {quality.reason or quality.figures()}")
    if not force.ran:
        return replace(base, reason=f"the force-only localiser did not run ({force.reason})")
    abstained = [lv.level for lv in force.levels if lv.abstained]
    if abstained:
        low = ", ".join(f"{lv.level} {lv.confidence:.2f}" for lv in force.levels if lv.abstained)
        return replace(base, reason=f"the force-only localiser abstained on {', '.join(abstained)} ({low})")
    if len(force.levels) < config.min_levels:
        return replace(
            base,
            reason=f"the force-only localiser found {len(force.levels)} level(s), fewer than "
            f"{config.min_levels}",
        )
    levels = tuple((lv.level, lv.start_mm, lv.end_mm, lv.confidence) for lv in force.levels)
    found = replace(base, levels=levels)
    labels, positions = found.labels(), analysis.positions_mm
    own = None
    if analysis.labels is not None and force.scores is not None:
        own = {"levels": force.scores.n_levels, "force_correct": force.scores.n_correct}
    return replace(
        found,
        us_agreeing=levels_agreeing(analysis.methods, "us", labels, positions),
        fusion_agreeing=levels_agreeing(analysis.methods, "fusion", labels, positions),
        own_labels=own,
    )


def session_ids(recordings: Sequence[Path]) -> list[str]:
    """A distinct id per recording: its session_id (metadata) or file stem, numbered when repeated."""
    ids: list[str] = []
    for path in recordings:
        try:
            meta = open_session(path).metadata
            name = str((meta.get("session_id") if isinstance(meta, dict) else None) or path.stem)
        except SpinefuseError:
            name = path.stem
        ids.append(name if name not in ids else f"{name}#{len(ids) + 1}")
    return ids


def pseudo_label_all(
    paths: Sequence[Path], bundle: ModelBundle, config: AdaptConfig, report: StageProgress
) -> list[PseudoLabelled]:
    """Every recording through `pseudo_label`, each under a distinct id (`session_ids`)."""
    found: list[PseudoLabelled] = []
    for k, (path, sid) in enumerate(zip(paths, session_ids(paths), strict=True), start=1):
        found.append(pseudo_label(path, bundle, config, sid))
        report("force pseudo-labels (analyze with the source bundle)", k, len(paths))
    return found


def split_recordings(
    recs: Sequence[PseudoLabelled], config: AdaptConfig
) -> tuple[list[PseudoLabelled], list[PseudoLabelled], str]:
    """(adapt, validate, split by) of the pseudo-labelled recordings: by subject, by recording when they
    come from one subject (`train.adapt`, step 2)."""
    subjects = sorted({r.subject_id for r in recs})
    by = "subject" if len(subjects) >= 2 else "recording"
    units = subjects if by == "subject" else sorted(r.session_id for r in recs)
    order = [units[i] for i in np.random.default_rng(config.seed).permutation(len(units))]
    n_val = min(len(units) - 1, max(1, round(config.val_fraction * len(units))))
    val = set(order[:n_val])

    def unit(r: PseudoLabelled) -> str:
        return r.subject_id if by == "subject" else r.session_id

    return [r for r in recs if unit(r) not in val], [r for r in recs if unit(r) in val], by


def refusal_reason(recs: Sequence[PseudoLabelled], config: AdaptConfig) -> str:
    usable = [r for r in recs if r.usable]
    why = "; ".join(f"{r.path}: {r.reason}" for r in recs if not r.usable)
    return (
        f"the force is not informative enough to adapt on: {len(usable)} of {len(recs)} recording(s) give "
        f"force pseudo-labels; adaptation needs at least two subjects, or two recordings of "
        f"one, whose force signal passes the signal check and whose force-only localiser finds at least "
        f"{config.min_levels} levels abstaining on none: one to adapt on, one to validate"
        + (f". Left out: {why}" if why else "")
    )

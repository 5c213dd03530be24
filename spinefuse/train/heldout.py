"""Held-out scores of trained models as a user gets them: every test recording through
`analyze.analyze_session` with its default options.

The numbers a bundle publishes (bundle.json `held_out`, the README) must be the numbers a user reproduces
with `spinefuse analyze`: the same signal check (on), decoding, calibration and abstention. Scoring the
localisers on their input sequences instead skips the signal check and so credits a method on a signal that
`analyze` would refuse. Reliance is not measured (`AnalyzeOptions(reliance=False)`): it adds two forward
passes and changes no level. Counts follow the one scoring rule of `evaluate.levels` (abstained is not
found).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..analyze import AnalyzeOptions, analyze_session, locate_levels
from ..errors import ConfigError
from ..evaluate.levels import SessionScores, missed_scores
from ..fusion.bundle import BundleDocument, ModelBundle, TrainingRecord
from ..fusion.designs import DesignName, FusionDesign
from ..fusion.localiser import load_localiser
from ..io import Labels, open_session
from ..levels.scheme import Method
from ..models.loading import load_frame_model
from ..progress import StageProgress
from ..results import Analysis, MethodResult
from ..signals.settings import SignalSettings

PIPELINE_OPTIONS = AnalyzeOptions(reliance=False)
"""`analyze_session`'s defaults, without the reliance measurement (it changes no level)."""
SCORED_BY = (
    "spinefuse analyze (analyze_session) with its default options: signal check on, levels decoded under "
    "the anatomical order, calibrated, abstained below 0.5 (abstained levels are not found)"
)


class HeldOutRecording(NamedTuple):
    """A labelled held-out recording and the ids it is reported under."""

    path: Path
    session_id: str
    subject_id: str


def training_bundle(
    root: Path,
    frame_cnn: Path | None,
    localisers: dict[Method, Path],
    settings: SignalSettings,
    *,
    simulated: bool | None = None,
    design: FusionDesign | None = None,
) -> ModelBundle:
    """The trained checkpoints as a loaded bundle, before bundle.json is written (`analyze_session` needs
    one); the trained ranges are not known yet, so no range warning is raised (they change no level).
    `design`: how its fusion combines the inputs (an `early-dropout` checkpoint relative to `root`)."""
    info = BundleDocument(
        localisers={v: str(p) for v, p in localisers.items()},
        signals=settings.to_dict(),
        trained_on=TrainingRecord(simulated=simulated),
        fusion_design=None if design is None else design.to_dict(),
    )
    dropout = None
    if design is not None and design.checkpoint:
        dropout = load_localiser(root / design.checkpoint)
    return ModelBundle(
        root,
        load_frame_model(frame_cnn) if frame_cnn is not None else None,
        {v: load_localiser(p) for v, p in localisers.items()},
        settings,
        info,
        source="training",
        design_localiser=dropout,
    )


class PipelineScores(NamedTuple):
    """Per method, one `SessionScores` per recording: the decoded levels and the raw per-sample argmax
    (None for a method that did not run on the recording)."""

    decoded: dict[Method, list[SessionScores]]
    raw: dict[Method, list[SessionScores | None]]
    designs: dict[str, list[SessionScores]]
    """Fusion by each design asked for (`pipeline_scores(designs=...)`)."""
    removed: dict[str, InputRemoved]
    """Per input ('force', 'us'): fusion and the other modality's localiser with that input taken out of
    the recording (`pipeline_scores(removals=True)`); empty otherwise."""


@dataclass
class InputRemoved:
    """Fusion against the remaining modality's localiser when one input is taken out of every recording."""

    fusion: list[SessionScores] = field(default_factory=list)
    single: list[SessionScores] = field(default_factory=list)
    levels_equal: int = 0
    """Predicted levels whose name, extent, confidence and abstention fusion gives exactly as the remaining
    localiser does (a level only one of them predicts counts as unequal)."""
    levels_compared: int = 0
    abstained_where_single_right: int = 0
    """Labelled levels fusion abstained on while the remaining localiser found them (right, not abstained)."""

    def add(self, fusion: MethodResult, single: MethodResult, labels: Labels, session_id: str) -> None:
        scores = [m.scores if m.scores is not None else missed_scores(labels) for m in (fusion, single)]
        self.fusion.append(replace(scores[0], session=session_id))
        self.single.append(replace(scores[1], session=session_id))
        mine = {lv.level: lv._replace(reliance=None) for lv in fusion.levels}
        theirs = {lv.level: lv._replace(reliance=None) for lv in single.levels}
        names = set(mine) | set(theirs)
        self.levels_compared += len(names)
        self.levels_equal += sum(mine.get(n) == theirs.get(n) for n in names)
        right = {s.level for s in scores[1].levels if s.correct}
        self.abstained_where_single_right += sum(
            1 for s in scores[0].levels if s.level in right and s.status == "abstained"
        )

    @classmethod
    def merged(cls, records: Sequence[InputRemoved]) -> InputRemoved:
        """The records of several sets of recordings as one."""
        out = cls()
        for r in records:
            out.fusion += r.fusion
            out.single += r.single
            out.levels_equal += r.levels_equal
            out.levels_compared += r.levels_compared
            out.abstained_where_single_right += r.abstained_where_single_right
        return out

    def summary(self) -> dict[str, Any]:
        return {
            "fusion": summary(self.fusion),
            "single": summary(self.single),
            "levels_equal": self.levels_equal,
            "levels_compared": self.levels_compared,
            "abstained_where_single_right": self.abstained_where_single_right,
        }


def pipeline_scores(
    bundle: ModelBundle,
    recordings: Sequence[HeldOutRecording],
    options: AnalyzeOptions = PIPELINE_OPTIONS,
    progress: StageProgress | None = None,
    designs: Sequence[DesignName] = (),
    removals: bool = False,
) -> PipelineScores:
    """Scores of every method of `bundle` on every recording, named by its `session_id`. A method that
    abstained as a whole scores every labelled level abstained; one that could not run (a missing stream)
    scores every level missed. Raises `ConfigError` for a recording without labels. `designs`: fusion
    designs scored as well, on the same signals (`PipelineScores.designs`); `removals`: fusion with each
    input taken out as well (`PipelineScores.removed`)."""
    decoded: dict[Method, list[SessionScores]] = {v: [] for v in bundle.localisers}
    raw: dict[Method, list[SessionScores | None]] = {v: [] for v in bundle.localisers}
    by_design: dict[str, list[SessionScores]] = {d: [] for d in designs}
    removed = {m: InputRemoved() for m in (("force", "us") if removals else ())}
    for done, rec in enumerate(recordings, start=1):
        analysis = analyze_session(rec.path, bundle, options, designs=tuple(designs))
        if analysis.labels is None:
            raise ConfigError(f"{rec.path}: held-out recordings need level labels to be scored")
        for name, method in analysis.designs.items():
            scores = method.scores if method.scores is not None else missed_scores(analysis.labels)
            by_design[name].append(replace(scores, session=rec.session_id))
        for variant in decoded:
            method = analysis.methods[variant]
            scores = method.scores if method.scores is not None else missed_scores(analysis.labels)
            decoded[variant].append(replace(scores, session=rec.session_id))
            raw[variant].append(
                None if method.raw_scores is None else replace(method.raw_scores, session=rec.session_id)
            )
        if removed:
            _remove_each_input(analysis, bundle, rec, options, removed)
        if progress:
            progress("scoring the held-out recordings as analyze does", done, len(recordings))
    return PipelineScores(decoded, raw, by_design, removed)


def _remove_each_input(
    analysis: Analysis,
    bundle: ModelBundle,
    rec: HeldOutRecording,
    options: AnalyzeOptions,
    removed: dict[str, InputRemoved],
) -> None:
    """Locate the levels again on the analysis's signals with each input taken out, as a recording without
    that stream is analysed."""
    assert analysis.labels is not None
    session = open_session(rec.path)
    for modality, record in removed.items():
        signals = replace(
            analysis.signals,
            **{modality: None},  # type: ignore[arg-type]
            missing=analysis.signals.missing | {modality: f"the {modality} input was taken out"},
        )
        quality = {m: q for m, q in analysis.signal_quality.items() if m != modality}
        methods = locate_levels(
            session,
            signals,
            bundle,
            rec.session_id,
            reliance=False,
            config=options.levels,
            quality=quality if options.signal_check.enabled else None,
        )
        other: Method = "us" if modality == "force" else "force"
        record.add(methods["fusion"], methods[other], analysis.labels, rec.session_id)


def summary(
    scores: Sequence[SessionScores], raw: Sequence[SessionScores | None] | None = None
) -> dict[str, Any]:
    """What bundle.json records per method: correct / abstained / wrong / missed / false positives of the
    labelled levels, the distance mean ± std [mm] over the predicted labelled levels, and (with `raw`) the
    levels the raw per-sample argmax gets right (a recording where the method did not run counts 0)."""
    distances = [d for s in scores for d in s.distances_mm]
    out: dict[str, Any] = {
        "correct_levels": sum(s.n_correct for s in scores),
        "abstained_levels": sum(s.n_abstained for s in scores),
        "wrong_levels": sum(s.n_wrong for s in scores),
        "missed_levels": sum(s.n_missed for s in scores),
        "false_positive_levels": sum(s.n_false_positives for s in scores),
        "levels": sum(s.n_levels for s in scores),
        "distance_mean_mm": float(np.mean(distances)) if distances else None,
        "distance_std_mm": float(np.std(distances)) if distances else None,
    }
    if raw is not None:
        out["raw_correct_levels"] = sum(s.n_correct for s in raw if s is not None)
    return out


def removed_table(removed: Mapping[str, InputRemoved]) -> list[str]:
    """Markdown lines: per input taken out, the remaining localiser's and fusion's levels right, how many of
    fusion's levels equal the localiser's, and where fusion abstained although the localiser was right."""
    lines = [
        "| input taken out | remaining localiser | fusion | fusion levels equal to the localiser's | "
        "fusion abstained where the localiser was right |",
        "|---|---|---|---|---|",
    ]
    for modality, record in removed.items():
        single, fusion = summary(record.single), summary(record.fusion)
        lines.append(
            f"| {'ultrasound' if modality == 'us' else modality} | "
            f"{single['correct_levels']}/{single['levels']} | "
            f"{fusion['correct_levels']}/{fusion['levels']} | "
            f"{record.levels_equal}/{record.levels_compared} | {record.abstained_where_single_right} |"
        )
    return lines

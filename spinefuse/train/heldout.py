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

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..analyze import AnalyzeOptions, analyze_session
from ..errors import ConfigError
from ..evaluate.levels import SessionScores, missed_scores
from ..fusion.bundle import BundleDocument, ModelBundle, TrainingRecord
from ..fusion.designs import DesignName, FusionDesign
from ..fusion.localiser import load_localiser
from ..fusion.sequence import Variant
from ..models.scoring import load_frame_model
from ..progress import StageProgress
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
    localisers: dict[Variant, Path],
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
    if design is not None and design.name == "early-dropout" and design.checkpoint:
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

    decoded: dict[Variant, list[SessionScores]]
    raw: dict[Variant, list[SessionScores | None]]
    designs: dict[str, list[SessionScores]]
    """Fusion by each design asked for (`pipeline_scores(designs=...)`)."""


def pipeline_scores(
    bundle: ModelBundle,
    recordings: Sequence[HeldOutRecording],
    options: AnalyzeOptions = PIPELINE_OPTIONS,
    progress: StageProgress | None = None,
    designs: Sequence[DesignName] = (),
) -> PipelineScores:
    """Scores of every method of `bundle` on every recording, named by its `session_id`. A method that
    abstained as a whole scores every labelled level abstained; one that could not run (a missing stream)
    scores every level missed. Raises `ConfigError` for a recording without labels. `designs`: fusion
    designs scored as well, on the same signals (`PipelineScores.designs`)."""
    decoded: dict[Variant, list[SessionScores]] = {v: [] for v in bundle.localisers}
    raw: dict[Variant, list[SessionScores | None]] = {v: [] for v in bundle.localisers}
    by_design: dict[str, list[SessionScores]] = {d: [] for d in designs}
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
        if progress:
            progress("scoring the held-out recordings as analyze does", done, len(recordings))
    return PipelineScores(decoded, raw, by_design)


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

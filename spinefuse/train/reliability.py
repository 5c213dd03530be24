"""Scoring a trained localiser on held-out sequences: decoded and raw levels, and how calibrated it is.

`evaluate_localiser` runs `fusion.localiser.localise` on each test sequence and scores both the decoded
levels and the raw per-sample argmax (`evaluate.levels.score_session`). It also gathers what calibration
is judged by (`fusion.calibration`, 15 equal-width bins), before (T = 1) and after temperature scaling:

- per sample: confidence = the largest class probability, correct = its class is the labelled one
  (labelled valid samples only; the argmax does not depend on T);
- per level: confidence = the mean probability of the level's class over its decoded run (what reports
  show), correct = the level is labelled and its IoU exceeds 0.5. The same decoded runs are used before
  and after, so the difference is the calibration alone.

A level whose calibrated confidence is below the threshold is abstained (`LocaliseConfig.abstain_below`);
`confident_wrong` counts the levels that were neither abstained nor correct: what abstention is for.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ..arrays import BoolArray, FloatArray
from ..errors import InputError
from ..evaluate.levels import SessionScores, score_session
from ..fusion.calibration import ReliabilityBins, reliability_bins
from ..fusion.localiser import LocaliseConfig, Localiser, localise
from ..fusion.sequence import Sequence1D
from ..levels.scheme import CORRECT_IOU, LEVEL_CLASSES
from ..notice import SIMULATED

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass(frozen=True)
class CalibrationRecord:
    """Confidences and outcomes of one localiser on held-out sequences (see the module docstring)."""

    temperature: float
    sample_before: FloatArray
    sample_after: FloatArray
    sample_correct: BoolArray
    level_before: FloatArray
    level_after: FloatArray
    level_correct: BoolArray
    level_abstained: BoolArray

    @classmethod
    def concat(cls, records: Iterable[CalibrationRecord]) -> CalibrationRecord:
        """All records pooled (the temperature: their mean)."""
        rs = list(records)
        if not rs:
            raise InputError("no calibration records to pool")
        return cls(
            float(np.mean([r.temperature for r in rs])),
            *(np.concatenate([getattr(r, f) for r in rs]) for f in _ARRAYS),
        )

    def bins(self, kind: str, when: str) -> ReliabilityBins:
        """Reliability bins of kind 'sample' or 'level', `when` 'before' or 'after' calibration."""
        conf = getattr(self, f"{kind}_{when}")
        return reliability_bins(conf, getattr(self, f"{kind}_correct"))

    def summary(self) -> dict[str, Any]:
        n_levels = int(self.level_correct.size)
        return {
            "temperature": self.temperature,
            "n_samples": int(self.sample_correct.size),
            "n_levels": n_levels,
            "ece_sample_before": self.bins("sample", "before").ece,
            "ece_sample_after": self.bins("sample", "after").ece,
            "ece_level_before": self.bins("level", "before").ece,
            "ece_level_after": self.bins("level", "after").ece,
            "abstained": int(self.level_abstained.sum()),
            "abstained_correct": int((self.level_abstained & self.level_correct).sum()),
            "confident_wrong": int((~self.level_abstained & ~self.level_correct).sum()),
        }


_ARRAYS = (
    "sample_before",
    "sample_after",
    "sample_correct",
    "level_before",
    "level_after",
    "level_correct",
    "level_abstained",
)


class LocaliserEvaluation(NamedTuple):
    """Test scores of the decoded levels and of the raw argmax, and the calibration record."""

    scores: list[SessionScores]
    raw_scores: list[SessionScores]
    calibration: CalibrationRecord


def evaluate_localiser(
    localiser: Localiser, test: Sequence[Sequence1D], config: LocaliseConfig | None = None
) -> LocaliserEvaluation:
    """Localise and score every labelled test sequence (see the module docstring)."""
    config = config or LocaliseConfig()
    scores: list[SessionScores] = []
    raw_scores: list[SessionScores] = []
    parts: dict[str, list[Any]] = {name: [] for name in _ARRAYS}
    for seq in test:
        if seq.labels is None:
            raise InputError(f"{seq.session_id}: test sequences need labels")
        loc = localise(localiser, seq, reliance=False, config=config)
        assert loc.raw_classes is not None
        declined = [name for name, est in loc.levels.items() if est.abstained]
        decoded = score_session(
            loc.classes, seq.positions_mm, seq.labels, session=seq.session_id, abstained=declined
        )
        scores.append(decoded)
        raw_scores.append(
            score_session(loc.raw_classes, seq.positions_mm, seq.labels, session=seq.session_id)
        )
        before = localiser.probabilities(seq)
        keep = seq.valid & (seq.classes >= 0)
        parts["sample_before"].append(before.max(axis=0)[keep])
        parts["sample_after"].append(loc.probabilities.max(axis=0)[keep])
        parts["sample_correct"].append((loc.raw_classes == seq.classes)[keep])
        # calibration judges whether a level would be right, so abstained levels count by their IoU here
        correct = {s.level: s.iou > CORRECT_IOU for s in decoded.levels}
        for name, run in loc.runs.items():
            parts["level_before"].append([float(np.mean(before[LEVEL_CLASSES[name], run.start : run.end]))])
            parts["level_after"].append([loc.levels[name].confidence])
            parts["level_correct"].append([correct.get(name, False)])
            parts["level_abstained"].append([loc.levels[name].abstained])
    flags = ("sample_correct", "level_correct", "level_abstained")
    arrays = [
        np.concatenate([np.asarray(p) for p in parts[n]]).astype(bool if n in flags else np.float64)
        if parts[n]
        else np.zeros(0, dtype=bool if n in flags else np.float64)
        for n in _ARRAYS
    ]
    temperature = localiser.temperature if config.calibrated else 1.0
    return LocaliserEvaluation(scores, raw_scores, CalibrationRecord(temperature, *arrays))


def reliability_figure(records: dict[str, CalibrationRecord], *, simulated: bool) -> Figure:
    """Reliability diagrams: one column per method, per sample (top) and per level (bottom); accuracy per
    confidence bin before (T = 1) and after temperature scaling, the diagonal is perfect calibration."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = max(1, len(records))
    fig = Figure(figsize=(3.0 * n, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, n, squeeze=False)
    for col, (method, record) in enumerate(records.items()):
        for row, kind in enumerate(("sample", "level")):
            ax = axes[row][col]
            ax.plot([0, 1], [0, 1], color="0.6", lw=0.8, ls="--")
            for when, colour, offset in (("before", "#c0392b", -0.25), ("after", "#1f4e79", 0.25)):
                b = record.bins(kind, when)
                width = (b.edges[1] - b.edges[0]) * 0.45
                centres = (b.edges[:-1] + b.edges[1:]) / 2 + offset * width
                full = b.counts > 0
                ax.bar(
                    centres[full],
                    b.accuracy[full],
                    width=width,
                    color=colour,
                    alpha=0.8,
                    label=f"{when} (ECE {b.ece:.3f})",
                )
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1)
            ax.set_title(f"{method}, per {kind}" + (f" (T = {record.temperature:.2f})" if row == 0 else ""))
            ax.set_xlabel("confidence")
            ax.set_ylabel("accuracy" if kind == "sample" else "fraction correct (IoU > 0.5)")
            ax.legend(loc="upper left", fontsize=7)
    if simulated:
        fig.suptitle(f"{SIMULATED} data", color="#c0392b")
    return fig

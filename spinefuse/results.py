"""The records of an analysis: each method's located levels, scores and provenance (`Analysis`).

What `analyze` returns and what report, cohort, label, replay and the robot read. Nothing here computes;
the records sit below every module that makes or reads them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from .arrays import FloatArray
from .evaluate.levels import SessionScores
from .fusion.designs import DesignName
from .fusion.localiser import Localisation
from .fusion.ranges import ScanFigures, TrainedRanges
from .io import Labels
from .levels.scheme import METHOD_NAMES, TRUSTED_FIRST, Method
from .signals.quality import SignalAgreement, SignalQuality
from .signals.session import SessionSignals


class LevelResult(NamedTuple):
    """One predicted level of one method. Positions along the scan [mm]; `base_position_m` is where the
    probe was (robot base frame [m]) when it passed the level's centre: the robot's target. `abstained`:
    its calibrated confidence is below the threshold (`LocaliseConfig.abstain_below`): reported with its
    figures, not counted as found."""

    level: str
    start_mm: float
    end_mm: float
    centre_mm: float
    confidence: float
    n_runs: int
    base_position_m: tuple[float, float, float] | None
    reliance: dict[str, float] | None
    abstained: bool = False

    def to_dict(self) -> dict[str, Any]:
        out = self._asdict()
        out["base_position_m"] = list(self.base_position_m) if self.base_position_m else None
        return out


@dataclass(frozen=True, eq=False)
class MethodResult:
    """One method on the session: its prediction and, with labels, its scores; or why it did not run.

    `abstained`: it did not run because its input signals carry no vertebral pattern (`reason` gives the
    figures; with labels, `scores` count every labelled level abstained); `inputs_removed`: inputs that
    fusion ran without for that reason ('force', 'us'). Abstained levels are never counted as found
    (`evaluate.levels`)."""

    variant: Method
    reason: str | None = None
    localisation: Localisation | None = None
    levels: tuple[LevelResult, ...] = ()
    scores: SessionScores | None = None
    raw_scores: SessionScores | None = None
    """Scores of the raw per-sample argmax (before decoding), for comparison."""
    abstained: bool = False
    inputs_removed: tuple[str, ...] = ()
    fallback: Method | None = None
    """Fusion only: the single-modality method whose levels fusion gives because its other input failed
    the signal check (`locate_levels`); None when the fusion network itself ran."""
    design: DesignName | None = None
    """Fusion only: the design that combined the inputs (`fusion.designs`); None for the single
    modalities and when fusion gave a single modality's levels (`fallback`)."""
    on_agreement: bool = False
    """Fusion only: neither input passed the signal check alone, and fusion read both because they agree
    (`Analysis.signal_agreement`)."""

    @property
    def found(self) -> tuple[LevelResult, ...]:
        """The levels not abstained."""
        return tuple(lv for lv in self.levels if not lv.abstained)

    @property
    def name(self) -> str:
        return METHOD_NAMES[self.variant]

    @property
    def ran(self) -> bool:
        return self.localisation is not None


def by_trust(methods: dict[Method, MethodResult]) -> list[MethodResult]:
    """The methods that ran, in `TRUSTED_FIRST`."""
    return [methods[v] for v in TRUSTED_FIRST if v in methods and methods[v].ran]


@dataclass(frozen=True, eq=False)
class Analysis:
    """Everything `analyze_session` found, with its provenance."""

    source: Path
    input_sha256: str
    session: dict[str, Any]
    simulated: bool
    labels: Labels | None
    signals: SessionSignals
    methods: dict[Method, MethodResult]
    models: dict[str, Any]
    options: dict[str, Any]
    timings_s: dict[str, float]
    software: dict[str, str]
    created: str
    warnings: tuple[str, ...] = ()
    signal_quality: dict[str, SignalQuality] = field(default_factory=dict)
    """The vertebral-pattern check of each signal the session has ('force', 'us')."""
    signal_agreement: SignalAgreement | None = None
    """Whether the force and ultrasound signals share a pattern (None without both): what fusion reads when
    one or neither passes alone."""
    scan: ScanFigures | None = None
    """The recording's period, speed, frame size and length, as compared with `trained_ranges`."""
    trained_ranges: TrainedRanges | None = None
    designs: dict[DesignName, MethodResult] = field(default_factory=dict)
    """Fusion by each design asked for besides the bundle's (`analyze_session(designs=...)`), on the same
    signals; `methods['fusion']` is the one the bundle (or the options) chose."""

    @property
    def positions_mm(self) -> FloatArray:
        return self.signals.grid.positions_mm

    @property
    def duration_s(self) -> float:
        return float(self.session.get("duration_s") or 0.0)

    @property
    def frame_scoring(self) -> str | None:
        """Where the frame CNN ran ('openvino fp32 on cpu'), and why it is not what was asked for if it is
        not; None when no frames were scored."""
        us = self.signals.us
        scoring = us.config.get("scoring") if us is not None else None
        if not scoring or "backend" not in scoring:
            return None
        ran = f"{scoring['backend']} {scoring.get('precision') or 'fp32'} on {scoring.get('device') or 'cpu'}"
        note = scoring.get("backend_note")
        return f"{ran} ({note})" if note else ran

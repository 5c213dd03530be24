"""Streaming level localisation: a level is named only once the probe has passed it, and never renamed.

The offline localiser (MS-TCN + ordered decoder, `fusion.localiser`) sees a truncated sequence as a whole
scan: it fits L1 near the truncation point and so names levels the probe has not reached and renames the
ones it passed (issue 23). The streaming localiser keeps the offline network and changes two things:

1. **Future padding.** Before the network runs, the sequence seen so far is continued past the probe by
   repeating its last `period_mm` of input (a periodic continuation, one vertebral period) up to
   `expected_span_mm` from the start of the scan, and at least `min_lookahead_mm` past the probe. The
   network then sees a scan that goes on, as the scans it was trained on did, rather than one that ends
   at the probe. At the stream's last update (`final`) the scan is whole and runs unpadded. Only the
   probabilities of the samples actually seen are kept; the padding is never decoded, so it cannot name
   anything.
2. **A commit rule** (`CommitRule`) on the decoded runs of each update: the next level in anatomical
   order (L5 → L1, the first one any level) is committed when it is the earliest decoded run after the
   last committed level, its decoded end lies at least `margin_mm` behind the probe's current position,
   its calibrated confidence (mean class probability over the run, as `localise`) is at least
   `min_confidence`, and it was so for `confirm_updates` updates in a row. A committed level keeps its
   name for good; its extent is refined while the decode keeps a run of that name overlapping it
   (IoU > `refine_iou`) that does not cross its neighbours.

Positions are along the scan [mm] (the label coordinate, `signals.grid`); times [s] from the stream's start.
The thresholds were chosen on validation sessions (`examples/online_levels.py`), not test ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..config import Config
from ..errors import ConfigError, SignalError
from ..io import Session
from ..levels.scheme import LEVELS, TRUSTED_FIRST, Method
from ..log import logger
from ..signals.grid import position_along_mm
from ..signals.session import SessionSignals
from .bundle import ModelBundle
from .calibration import softmax
from .localiser import LocaliseConfig, Localiser, localisation_of
from .sequence import Sequence1D, network_inputs, signals_sequence

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StreamingConfig(Config):
    """Settings of the streaming localiser (module docstring); lengths along the scan [mm]."""

    margin_mm: float = 5.0
    """A level is committed only when its decoded end lies at least this far behind the probe."""
    min_confidence: float = 0.7
    """Calibrated confidence [0, 1] a level needs to be committed (≥ the localiser's abstain threshold)."""
    confirm_updates: int = 1
    """Consecutive updates the candidate must pass the rule in (same name, overlapping extent)."""
    expected_span_mm: float = 230.0
    """The padded sequence reaches at least this far from the scan's start (sacrum to past L1)."""
    min_lookahead_mm: float = 40.0
    """... and at least this far past the probe."""
    period_mm: float = 35.0
    """Length of the last stretch of input repeated as the continuation (about one vertebral period)."""
    refine_iou: float = 0.5
    """A committed level's extent follows a decoded run of its name overlapping it by more than this."""

    def __post_init__(self) -> None:
        if self.margin_mm < 0 or self.min_lookahead_mm < 0 or self.expected_span_mm < 0:
            raise ConfigError("streaming margin, look-ahead and expected span must be ≥ 0 mm")
        if not self.period_mm > 0:
            raise ConfigError(f"streaming padding period must be positive, not {self.period_mm!r} mm")
        if not 0.0 <= self.min_confidence <= 1.0 or not 0.0 <= self.refine_iou < 1.0:
            raise ConfigError("min_confidence must lie in [0, 1] and refine_iou in [0, 1)")
        if self.confirm_updates < 1:
            raise ConfigError(f"confirm_updates must be at least 1, not {self.confirm_updates}")


class Run(NamedTuple):
    """One decoded level run of an update: extent [mm] and calibrated confidence [0, 1]."""

    level: str
    start_mm: float
    end_mm: float
    confidence: float


class CommittedLevel(NamedTuple):
    """A level the stream has named: extent [mm] (refined since), confidence [0, 1], and when it was
    committed: session time [s] and the probe's position then [mm]."""

    level: str
    start_mm: float
    end_mm: float
    confidence: float
    committed_t_s: float
    committed_probe_mm: float
    refinements: int = 0

    @property
    def centre_mm(self) -> float:
        return (self.start_mm + self.end_mm) / 2.0

    def to_dict(self) -> dict[str, Any]:
        return {**self._asdict(), "centre_mm": self.centre_mm}


def _iou(a0: float, a1: float, b0: float, b1: float) -> float:
    inter = max(0.0, min(a1, b1) - max(a0, b0))
    union = max(a1, b1) - min(a0, b0)
    return inter / union if union > 0 else 0.0


class CommitRule:
    """The commit state machine over decoded runs (module docstring, point 2). Pure: no model."""

    def __init__(self, config: StreamingConfig | None = None) -> None:
        self.config = config or StreamingConfig()
        self.committed: list[CommittedLevel] = []
        self._streak: list[Run] = []

    @property
    def pending(self) -> str | None:
        """The level the stream expects to commit next (None once L1 is committed)."""
        if not self.committed:
            return LEVELS[0]
        k = LEVELS.index(self.committed[-1].level) + 1
        return LEVELS[k] if k < len(LEVELS) else None

    def _refine(self, runs: Sequence[Run]) -> None:
        tol = self.config.refine_iou
        for i, c in enumerate(self.committed):
            match = [
                r
                for r in runs
                if r.level == c.level and _iou(r.start_mm, r.end_mm, c.start_mm, c.end_mm) > tol
            ]
            if not match:
                continue
            r = match[0]
            lo = self.committed[i - 1].end_mm if i > 0 else -np.inf
            hi = self.committed[i + 1].start_mm if i + 1 < len(self.committed) else np.inf
            if r.start_mm < lo or r.end_mm > hi or (r.start_mm, r.end_mm) == (c.start_mm, c.end_mm):
                continue
            self.committed[i] = c._replace(
                start_mm=r.start_mm, end_mm=r.end_mm, confidence=r.confidence, refinements=c.refinements + 1
            )

    def update(self, t_s: float, probe_mm: float, runs: Sequence[Run]) -> list[CommittedLevel]:
        """Apply one update's decoded runs (any order) with the probe at `probe_mm` [mm] at `t_s` [s]; the
        newly committed levels (at most one per update)."""
        cfg = self.config
        ordered = sorted(runs, key=lambda r: r.start_mm)
        self._refine(ordered)
        nxt = self.pending
        if nxt is None:
            return []
        after = self.committed[-1].end_mm if self.committed else -np.inf
        later = [r for r in ordered if r.start_mm >= after - 1e-9]
        cand = later[0] if later else None
        ok = (
            cand is not None
            and (not self.committed or cand.level == nxt)
            and cand.end_mm <= probe_mm - cfg.margin_mm
            and cand.confidence >= cfg.min_confidence
        )
        if not ok or cand is None:
            self._streak = []
            return []
        if self._streak and not (
            self._streak[-1].level == cand.level
            and _iou(cand.start_mm, cand.end_mm, self._streak[-1].start_mm, self._streak[-1].end_mm) > 0.5
        ):
            self._streak = []
        self._streak.append(cand)
        if len(self._streak) < cfg.confirm_updates:
            return []
        self._streak = []
        level = CommittedLevel(cand.level, cand.start_mm, cand.end_mm, cand.confidence, t_s, probe_mm)
        self.committed.append(level)
        logger.debug("streaming: committed %s [%.1f, %.1f] mm at probe %.1f mm", *level[:3], probe_mm)
        return [level]


def padded_probabilities(
    localiser: Localiser, seq: Sequence1D, probe_mm: float, config: StreamingConfig, temperature: float
) -> FloatArray:
    """Calibrated class probabilities C×T of the samples of `seq`, the network having seen `seq`
    continued periodically past the probe (module docstring, point 1)."""
    pos = seq.positions_mm
    step = float(np.median(np.diff(pos))) if pos.size > 1 else 1.0
    reach = max(config.expected_span_mm, probe_mm + config.min_lookahead_mm)
    n_pad = max(0, round((reach - float(pos[-1])) / step))
    period = max(1, round(config.period_mm / step))
    x, mask = network_inputs(seq, localiser.variant)
    if n_pad and x.shape[2] >= period:
        tail = x[:, :, -period:]
        reps = np.tile(tail, (1, 1, n_pad // period + 1))[:, :, :n_pad]
        x = np.ascontiguousarray(np.concatenate([x, reps], axis=2), dtype=np.float32)
        mask = np.concatenate([mask, np.ones((1, 1, n_pad), dtype=np.float32)], axis=2)
    logits = np.asarray(localiser.network(x, mask)[-1, 0], dtype=np.float64)
    return softmax(logits, temperature)[:, : pos.size]


def decode_runs(
    localiser: Localiser,
    seq: Sequence1D,
    probe_mm: float,
    config: StreamingConfig,
    localise: LocaliseConfig | None = None,
) -> list[Run]:
    """The level runs of the padded probabilities under the anatomical order (as `localise` decodes)."""
    localise = localise or LocaliseConfig()
    temperature = localiser.temperature if localise.calibrated else 1.0
    probs = padded_probabilities(localiser, seq, probe_mm, config, temperature)
    loc = localisation_of(
        localiser.variant,
        probs,
        seq,
        durations=localiser.durations,
        priors=localiser.class_priors,
        config=replace(localise, constrained=True),
        temperature=temperature,
    )
    out = [Run(name, est.start_mm, est.end_mm, est.confidence) for name, est in loc.levels.items()]
    return sorted(out, key=lambda r: r.start_mm)


def stream_sequence(signals: SessionSignals, variant: Method) -> Sequence1D | None:
    """The input sequence of `variant` from the signals so far, or None when an input is missing or no
    sample is valid (as `analyze` builds it, without labels)."""
    seq = signals_sequence(signals, variant, "stream")
    return None if isinstance(seq, str) else seq


def probe_position_mm(session: Session, signals: SessionSignals) -> float:
    """Where the probe is now along the scan [mm]: its last pose sample on the signals' axis."""
    if session.pose is None or len(session.pose.t_ns) == 0:
        raise SignalError(f"{session.source}: no probe pose yet")
    value = float(position_along_mm(signals.axis, session.pose, session.pose.t_ns[-1:])[0])
    if not np.isfinite(value):
        raise SignalError(f"{session.source}: the probe's last position is not finite")
    return value


@dataclass(frozen=True)
class StreamUpdate:
    """The streaming estimate at session time `t_s` [s] with the probe at `probe_mm` [mm]: the committed
    levels, the level expected next (`pending`), the method that streamed, and a note when none could."""

    t_s: float
    probe_mm: float | None
    committed: tuple[CommittedLevel, ...]
    pending: str | None
    method: Method | None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s,
            "probe_mm": self.probe_mm,
            "committed": [c.to_dict() for c in self.committed],
            "pending": self.pending,
            "method": self.method,
            "note": self.note,
        }


class StreamingLocaliser:
    """Streams one bundle's localiser (the first of `TRUSTED_FIRST` that can run) through `CommitRule`."""

    def __init__(
        self,
        bundle: ModelBundle,
        config: StreamingConfig | None = None,
        localise: LocaliseConfig | None = None,
    ) -> None:
        self.bundle = bundle
        self.config = config or StreamingConfig()
        self.localise = localise or LocaliseConfig()
        if self.config.min_confidence < self.localise.abstain_below:
            raise ConfigError(
                f"streaming min_confidence {self.config.min_confidence:g} is below the localiser's abstain "
                f"threshold {self.localise.abstain_below:g}"
            )
        self.rule = CommitRule(self.config)

    @property
    def committed(self) -> tuple[CommittedLevel, ...]:
        return tuple(self.rule.committed)

    def update(
        self, t_s: float, session: Session, signals: SessionSignals, *, final: bool = False
    ) -> StreamUpdate:
        """One update from the session and its signals as known at `t_s` [s]. `final`: the stream has
        ended, so the whole scan is known and the network sees it unpadded (as offline)."""
        probe = probe_position_mm(session, signals)
        config = replace(self.config, expected_span_mm=0.0, min_lookahead_mm=0.0) if final else self.config
        for variant in TRUSTED_FIRST:
            localiser = self.bundle.localisers.get(variant)
            seq = stream_sequence(signals, variant) if localiser is not None else None
            if localiser is None or seq is None:
                continue
            runs = decode_runs(localiser, seq, probe, config, self.localise)
            self.rule.update(t_s, probe, runs)
            return StreamUpdate(t_s, probe, self.committed, self.rule.pending, variant)
        return StreamUpdate(t_s, probe, self.committed, self.rule.pending, None, "no localiser could run yet")

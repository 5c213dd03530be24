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
   (IoU > `refine_iou`) that does not cross its neighbours. A run longer than `max_run_ratio` times the
   typical level length (the decoder's, learned from the training labels) is two levels decoded as one
   (the next level's start not yet told apart): it is neither committed nor taken as a refinement. A run
   whose centre lies more than `max_spacing_ratio` typical vertebral periods (the decoder's typical level
   + gap length) past the level committed before it is not committed either: adjacent levels are one
   period apart, so a run two periods on is the level after the next decoded under the next one's name
   (on validation this was how most wrong commits came about). After the first commit, levels are
   counted (`name_by_order`): the run that passes the rule next is the next level whatever the decode
   called it. Past L1 the padding shows the network the start of a sixth bump, and the decode then
   shifts its names by one (L1's run called L2) until the scan ends; counted, L1 need not wait for the
   end (its extent is still refined only by runs decoded under its name).

The posterior streamed is the one `analyze` acts on (`TRUSTED_FIRST`), made as `analyze.locate_levels`
makes it: fusion combines force and US as the bundle's design says (`fusion.designs`: the early network,
the early-dropout network, or the late or gated pool of the force and US localisers' calibrated
posteriors, each network seeing its own input padded), and a modality whose signal fails the vertebral-
pattern check (`signals.quality`) or is missing leaves fusion to the other modality's own localiser
unless the two signals agree (then fusion reads both, as with both failed); with both failed and no
agreement nothing is named. The check is acted on once the signals seen span `check_from_mm`
(a check of the first centimetres fails for want of length, not of a pattern; acting on it from the start
delays the first commits but keeps an uninformative modality out, which validation preferred). At the
stream's last update the whole scan is known: unpadded, checked as `analyze` checks it, the decoded runs
are `analyze`'s levels of the same method (`StreamUpdate.runs`).

Positions are along the scan [mm] (the label coordinate, `signals.grid`); times [s] from the stream's start.
The defaults of `StreamingConfig` are the settings `examples/online_levels.py` chose on validation
sessions (its point 1; `examples/results/online_levels_simulated.md`), not on test ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from ..arrays import FloatArray
from ..config import Config
from ..errors import ConfigError, SignalError
from ..io import Session
from ..levels.scheme import LEVELS, TRUSTED_FIRST, Method
from ..log import logger
from ..signals.grid import position_along_mm
from ..signals.quality import SignalCheckConfig
from ..signals.session import SessionSignals, check_signals, signals_agreement
from .bundle import ModelBundle
from .calibration import softmax
from .decode import Durations
from .designs import FusionDesign, fuse
from .localiser import LocaliseConfig, Localiser, localisation_of
from .sequence import Sequence1D, network_inputs, signals_sequence

MODALITIES: tuple[Method, Method] = ("force", "us")


@dataclass(frozen=True)
class StreamingConfig(Config):
    """Settings of the streaming localiser (module docstring); lengths along the scan [mm]."""

    margin_mm: float = 3.0
    """A level is committed only when its decoded end lies at least this far behind the probe."""
    min_confidence: float = 0.8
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
    check_from_mm: float = 0.0
    """A failed signal check removes a modality once the signals seen span this far [mm] (the final
    update always acts on it, as `analyze`); before, both inputs are used as they are."""
    max_run_ratio: float = 1.3
    """A run longer than this times the typical level length is not committed nor refines one."""
    max_spacing_ratio: float = 1.3
    """A level is committed only when its centre lies within this many typical vertebral periods (typical
    level + gap length, the decoder's) of the level committed before it: adjacent levels are one period
    apart, and a run two periods on is the level after it decoded under this name."""
    name_by_order: bool = True
    """After the first commit, the run that follows the last committed level takes the next level's name
    in anatomical order whatever name the decode gave it (the levels counted from the first committed
    one); otherwise it must be decoded under that name."""

    def __post_init__(self) -> None:
        if self.margin_mm < 0 or self.min_lookahead_mm < 0 or self.expected_span_mm < 0:
            raise ConfigError("streaming margin, look-ahead and expected span must be ≥ 0 mm")
        if not self.period_mm > 0:
            raise ConfigError(f"streaming padding period must be positive, not {self.period_mm!r} mm")
        if not 0.0 <= self.min_confidence <= 1.0 or not 0.0 <= self.refine_iou < 1.0:
            raise ConfigError("min_confidence must lie in [0, 1] and refine_iou in [0, 1)")
        if self.confirm_updates < 1:
            raise ConfigError(f"confirm_updates must be at least 1, not {self.confirm_updates}")
        if not self.max_run_ratio > 1.0:
            raise ConfigError(f"max_run_ratio must exceed 1, not {self.max_run_ratio!r}")
        if not self.max_spacing_ratio > 1.0:
            raise ConfigError(f"max_spacing_ratio must exceed 1, not {self.max_spacing_ratio!r}")
        if not self.check_from_mm >= 0:
            raise ConfigError(f"check_from_mm must be ≥ 0 mm, not {self.check_from_mm!r}")


class Run(NamedTuple):
    """One decoded level run of an update: extent [mm] and calibrated confidence [0, 1]."""

    level: str
    start_mm: float
    end_mm: float
    confidence: float

    def to_dict(self) -> dict[str, Any]:
        return self._asdict()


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


def runs_after(committed: Sequence[CommittedLevel], runs: Sequence[Run]) -> list[Run]:
    """The runs that start at or after the end of the last committed level, in order along the scan (all
    of them while nothing is committed)."""
    after = committed[-1].end_mm if committed else -np.inf
    return sorted((r for r in runs if r.start_mm >= after - 1e-9), key=lambda r: r.start_mm)


class CommitRule:
    """The commit state machine over decoded runs (module docstring, point 2). Pure: no model."""

    def __init__(
        self,
        config: StreamingConfig | None = None,
        typical_level_mm: float = 18.5,
        typical_gap_mm: float = 17.0,
    ) -> None:
        self.config = config or StreamingConfig()
        self.max_run_mm = self.config.max_run_ratio * typical_level_mm
        """Longest run [mm] committed or taken as a refinement."""
        self.max_spacing_mm = self.config.max_spacing_ratio * (typical_level_mm + typical_gap_mm)
        """Farthest [mm] a committed level's centre may lie from the one committed before it."""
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
            if r.end_mm - r.start_mm > self.max_run_mm:
                continue
            self.committed[i] = c._replace(
                start_mm=r.start_mm, end_mm=r.end_mm, confidence=r.confidence, refinements=c.refinements + 1
            )

    def _passed(self, run: Run, probe_mm: float) -> bool:
        """Whether `run` ends `margin_mm` behind the probe and is not two levels in one."""
        return run.end_mm <= probe_mm - self.config.margin_mm and run.end_mm - run.start_mm <= self.max_run_mm

    def _commit_next(self, t_s: float, probe_mm: float, ordered: Sequence[Run]) -> CommittedLevel | None:
        cfg = self.config
        nxt = self.pending
        if nxt is None:
            return None
        later = runs_after(self.committed, ordered)
        cand = later[0] if later else None
        ok = (
            cand is not None
            and (not self.committed or cand.level == nxt or cfg.name_by_order)
            and self._passed(cand, probe_mm)
            and cand.confidence >= cfg.min_confidence
            and (
                not self.committed
                or (cand.start_mm + cand.end_mm) / 2.0 - self.committed[-1].centre_mm <= self.max_spacing_mm
            )
        )
        if not ok or cand is None:
            self._streak = []
            return None
        if self._streak and not (
            self._streak[-1].level == cand.level
            and _iou(cand.start_mm, cand.end_mm, self._streak[-1].start_mm, self._streak[-1].end_mm) > 0.5
        ):
            self._streak = []
        self._streak.append(cand)
        if len(self._streak) < cfg.confirm_updates:
            return None
        self._streak = []
        name = nxt if self.committed else cand.level
        level = CommittedLevel(name, cand.start_mm, cand.end_mm, cand.confidence, t_s, probe_mm)
        self.committed.append(level)
        logger.debug("streaming: committed %s [%.1f, %.1f] mm at probe %.1f mm", *level[:3], probe_mm)
        return level

    def update(self, t_s: float, probe_mm: float, runs: Sequence[Run]) -> list[CommittedLevel]:
        """Apply one update's decoded runs (any order) with the probe at `probe_mm` [mm] at `t_s` [s]; the
        newly committed levels, in order (several when several have passed the rule: a level is committed
        as soon as it passes, with `confirm_updates` 1, also right after its predecessor)."""
        ordered = sorted(runs, key=lambda r: r.start_mm)
        self._refine(ordered)
        new: list[CommittedLevel] = []
        while (level := self._commit_next(t_s, probe_mm, ordered)) is not None:
            new.append(level)
        return new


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
        reps = np.tile(x[:, :, -period:], (1, 1, n_pad // period + 1))[:, :, :n_pad]
        x = np.ascontiguousarray(np.concatenate([x, reps], axis=2), dtype=np.float32)
        mask = np.concatenate([mask, np.ones((1, 1, n_pad), dtype=np.float32)], axis=2)
    logits = np.asarray(localiser.network(x, mask)[-1, 0], dtype=np.float64)
    return softmax(logits, temperature)[:, : pos.size]


class Posterior(NamedTuple):
    """What one update decodes: the class probabilities C×T on `seq`'s grid and how to decode them
    (`localisation_of`), the method they stand for and, for fusion by one modality, which one."""

    method: Method
    probabilities: FloatArray
    seq: Sequence1D
    durations: Durations
    priors: FloatArray | None
    temperature: float
    fallback: Method | None = None


def decode_posterior(posterior: Posterior, localise: LocaliseConfig | None = None) -> list[Run]:
    """The level runs of `posterior` under the anatomical order, with their confidences (as `localise`;
    always constrained: the commit rule reads ordered runs)."""
    localise = localise or LocaliseConfig()
    loc = localisation_of(
        posterior.method,
        posterior.probabilities,
        posterior.seq,
        durations=posterior.durations,
        priors=posterior.priors,
        config=replace(localise, constrained=True),
        temperature=posterior.temperature,
    )
    out = [Run(name, est.start_mm, est.end_mm, est.confidence) for name, est in loc.levels.items()]
    return sorted(out, key=lambda r: r.start_mm)


def decode_runs(
    localiser: Localiser,
    seq: Sequence1D,
    probe_mm: float,
    config: StreamingConfig,
    localise: LocaliseConfig | None = None,
) -> list[Run]:
    """The level runs of one localiser's padded probabilities under the anatomical order."""
    localise = localise or LocaliseConfig()
    temperature = localiser.temperature if localise.calibrated else 1.0
    probs = padded_probabilities(localiser, seq, probe_mm, config, temperature)
    posterior = Posterior(
        localiser.variant, probs, seq, localiser.durations, localiser.class_priors, temperature
    )
    return decode_posterior(posterior, localise)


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
    levels, the level expected next (`pending`), the method that streamed (`fallback`: the modality
    fusion fell back to), this update's decoded runs, and a note (why none could stream, which input a
    failed check removed)."""

    t_s: float
    probe_mm: float | None
    committed: tuple[CommittedLevel, ...]
    pending: str | None
    method: Method | None
    note: str = ""
    runs: tuple[Run, ...] = ()
    fallback: Method | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s,
            "probe_mm": self.probe_mm,
            "committed": [c.to_dict() for c in self.committed],
            "pending": self.pending,
            "method": self.method,
            "fallback": self.fallback,
            "runs": [r.to_dict() for r in self.runs],
            "note": self.note,
        }


class StreamingLocaliser:
    """Streams the posterior `analyze` acts on (module docstring) through `CommitRule`."""

    def __init__(
        self,
        bundle: ModelBundle,
        config: StreamingConfig | None = None,
        localise: LocaliseConfig | None = None,
        signal_check: SignalCheckConfig | None = None,
    ) -> None:
        self.bundle = bundle
        self.config = config or StreamingConfig()
        self.localise = localise or LocaliseConfig()
        self.signal_check = signal_check or SignalCheckConfig()
        if self.config.min_confidence < self.localise.abstain_below:
            raise ConfigError(
                f"streaming min_confidence {self.config.min_confidence:g} is below the localiser's abstain "
                f"threshold {self.localise.abstain_below:g}"
            )
        design = bundle.design  # its fitted parameters serve a design asked for instead (as analyze)
        chosen = self.localise.fusion_design
        self.design: FusionDesign = design if chosen in (None, design.name) else replace(design, name=chosen)
        durations = next(iter(bundle.localisers.values())).durations
        self.rule = CommitRule(self.config, durations.level.typical_mm, durations.gap.typical_mm)

    @property
    def committed(self) -> tuple[CommittedLevel, ...]:
        return tuple(self.rule.committed)

    def failed_inputs(self, signals: SessionSignals, final: bool = False) -> dict[str, str]:
        """The modalities whose signal fails the check (with why), once it is acted on (`check_from_mm`)."""
        if not self.signal_check.enabled:
            return {}
        grid = signals.grid
        if not final and grid.end_mm - grid.start_mm < self.config.check_from_mm:
            return {}
        quality = check_signals(signals, self.signal_check)
        return {m: str(q.reason) for m, q in quality.items() if not q.informative}

    def posterior(
        self, signals: SessionSignals, probe_mm: float, *, final: bool = False
    ) -> tuple[Posterior | None, str]:
        """The posterior of this update (None when no method can run) and a note on what was left out."""
        failed = self.failed_inputs(signals, final)
        note = "; ".join(failed.values())
        agreement = signals_agreement(signals, self.signal_check) if failed else None
        agreed = agreement is not None and agreement.acted_on and agreement.agrees
        if agreed:
            note += "; fusion reads both: they agree"
        for variant in TRUSTED_FIRST:
            found = self._posterior(
                variant, signals, probe_mm, final, {} if agreed and variant == "fusion" else failed
            )
            if found is not None:
                return found, note
        return None, note or "no localiser could run yet"

    def _probabilities(
        self, localiser: Localiser, seq: Sequence1D, probe_mm: float, final: bool
    ) -> Posterior:
        """`localiser`'s calibrated probabilities on `seq`: padded past the probe, or as offline (`final`)."""
        temperature = localiser.temperature if self.localise.calibrated else 1.0
        if final:
            probs = localiser.probabilities(seq, temperature)
        else:
            probs = padded_probabilities(localiser, seq, probe_mm, self.config, temperature)
        return Posterior(
            localiser.variant, probs, seq, localiser.durations, localiser.class_priors, temperature
        )

    def _posterior(
        self,
        variant: Method,
        signals: SessionSignals,
        probe_mm: float,
        final: bool,
        failed: dict[str, str],
    ) -> Posterior | None:
        """`variant`'s posterior as `analyze.locate_levels` makes it, or None where it would not run."""
        localisers = self.bundle.localisers
        inputs = MODALITIES if variant == "fusion" else (variant,)
        weak = frozenset(m for m in inputs if m in failed)
        lost = weak | {m for m in inputs if getattr(signals, m) is None}
        if len(lost) == len(inputs):
            return None
        if variant == "fusion" and len(lost) == 1:
            other: Method = "us" if "force" in lost else "force"
            if other in localisers:
                single = self._posterior(other, signals, probe_mm, final, failed)
                return None if single is None else single._replace(method="fusion", fallback=other)
        seq = signals_sequence(signals, variant, "stream", removed=weak)
        if isinstance(seq, str):
            return None
        if variant != "fusion":
            own = localisers.get(variant)
            return None if own is None else self._probabilities(own, seq, probe_mm, final)
        design = self.design
        if design.pools:
            if lost or not all(m in localisers for m in MODALITIES):
                return None
            force_seq, us_seq = stream_sequence(signals, "force"), stream_sequence(signals, "us")
            if force_seq is None or us_seq is None:
                return None
            p_force = self._probabilities(localisers["force"], force_seq, probe_mm, final).probabilities
            p_us = self._probabilities(localisers["us"], us_seq, probe_mm, final).probabilities
            reference = localisers["force"]
            pooled = fuse(design, p_force, p_us, seq.positions_mm)
            return Posterior("fusion", pooled, seq, reference.durations, reference.class_priors, 1.0)
        network = self.bundle.design_localiser if design.name == "early-dropout" else localisers.get("fusion")
        return None if network is None else self._probabilities(network, seq, probe_mm, final)

    def update(
        self, t_s: float, session: Session, signals: SessionSignals, *, final: bool = False
    ) -> StreamUpdate:
        """One update from the session and its signals as known at `t_s` [s]. `final`: the stream has
        ended, so the whole scan is known: the network sees it unpadded and the signal check acts (as
        offline)."""
        probe = probe_position_mm(session, signals)
        posterior, note = self.posterior(signals, probe, final=final)
        if posterior is None:
            return StreamUpdate(t_s, probe, self.committed, self.rule.pending, None, note)
        runs = decode_posterior(posterior, self.localise)
        self.rule.update(t_s, probe, runs)
        return StreamUpdate(
            t_s,
            probe,
            self.committed,
            self.rule.pending,
            posterior.method,
            note,
            tuple(runs),
            posterior.fallback,
        )

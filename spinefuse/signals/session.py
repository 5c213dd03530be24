"""Both signals of one session on a common grid, doing what can be done when a stream is missing.

`session_signals` never fails because one modality is missing: the reason is recorded instead and the
other signal is still computed. Without a probe pose there is no position along the spine and nothing to
compute (`SignalError`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from ..errors import SignalError
from ..io.session import Session
from ..progress import CountProgress
from .convention import ConventionChoice, ConventionDecision
from .force import ForceSignal, force_signal
from .force_convention import session_force_convention
from .grid import SpatialGrid, SpineAxis, fit_spine_axis, make_grid, position_along_mm
from .quality import (
    AGREEMENT_PRESET,
    SignalAgreement,
    SignalCheckConfig,
    SignalQuality,
    check_agreement,
    check_signal,
)
from .settings import SignalSettings
from .ultrasound import UltrasoundSignal, session_ultrasound_signal

if TYPE_CHECKING:
    from ..models.frame_model import FrameModel
    from ..models.frame_region import FrameRegion
    from ..models.scoring import FrameScores
    from ..models.scoring_config import ScoringConfig


@dataclass(frozen=True, eq=False)
class SessionSignals:
    """The grid, the spine axis and the signals; `missing` names why a signal is absent."""

    grid: SpatialGrid
    axis: SpineAxis
    force: ForceSignal | None
    us: UltrasoundSignal | None
    settings: SignalSettings
    missing: dict[str, str] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    frame_region: FrameRegion | None = None
    """The image region the frames were prepared with before the frame CNN (`models.frame_region`); None
    when no frames were scored here. Also recorded in `us.config['frame_region']` (report.json)."""


def session_signals(
    session: Session,
    frame_model: FrameModel | None,
    settings: SignalSettings | None = None,
    *,
    scoring: ScoringConfig | None = None,
    scores: FrameScores | None = None,
    progress: CountProgress | None = None,
    force_convention: ConventionChoice = "auto",
    prepare_frames: bool = True,
) -> SessionSignals:
    """Force and ultrasound signals of `session`. Frames are scored with `frame_model` when both exist
    (or `scores` of them are given, e.g. from an online scorer); otherwise a recorded probability stream is
    used; otherwise the ultrasound signal is missing. `force_convention`: 'auto' decides the sign
    convention of the along-spine force from the recording (or its metadata's declaration), 'reaction' or
    'applied' declares it (`signals.convention`). With `prepare_frames` the frames are cropped to their
    image region (`models.frame_region`, decided once from a sample of them) before the CNN scores them."""
    import time

    from ..models.frame_region import session_frame_region
    from ..models.scoring import score_frames

    settings = settings or SignalSettings()
    if session.pose is None:
        raise SignalError(f"{session.source}: no probe pose; positions along the spine cannot be computed")
    axis = fit_spine_axis(session.pose)
    grid = make_grid(position_along_mm(axis, session.pose, session.pose.t_ns), step_mm=settings.step_mm)
    missing: dict[str, str] = {}
    timings: dict[str, float] = {}
    force: ForceSignal | None = None
    start = time.perf_counter()
    if session.wrench is None:
        missing["force"] = "the session has no wrench (force/torque) stream"
    else:
        try:
            force = force_signal(session, grid, settings.force, axis, convention=force_convention)
        except SignalError as exc:
            missing["force"] = str(exc)
    timings["force_signal"] = time.perf_counter() - start
    start = time.perf_counter()
    has_frames = session.frames is not None and len(session.frames) > 0
    region: FrameRegion | None = None
    if scores is None and has_frames and frame_model is not None:
        assert session.frames is not None
        frames = session.frames
        if prepare_frames:
            region = session_frame_region(session)
            frames = region.prepared_stream(frames) if region is not None else frames
        scores = score_frames(frame_model, frames, scoring, progress=progress)
    timings["frame_scoring"] = time.perf_counter() - start
    start = time.perf_counter()
    us: UltrasoundSignal | None = None
    if scores is None and session.probability is None:
        if not has_frames:
            missing["us"] = "the session has no ultrasound frames and no recorded probability stream"
        else:
            missing["us"] = "no frame CNN to score the frames (and no recorded probability stream)"
    else:
        try:
            us = session_ultrasound_signal(session, scores, grid, settings.us, axis)
            if region is not None:
                us = replace(us, config=us.config | {"frame_region": region.to_dict()})
        except SignalError as exc:
            missing["us"] = str(exc)
    timings["us_signal"] = time.perf_counter() - start
    return SessionSignals(grid, axis, force, us, settings, missing, timings, region)


def check_signals(
    signals: SessionSignals, config: SignalCheckConfig | None = None
) -> dict[str, SignalQuality]:
    """The check of every signal the session has ('force', 'us'); a missing signal has no entry."""
    config = config or SignalCheckConfig()
    step = signals.grid.step_mm
    out: dict[str, SignalQuality] = {}
    if signals.force is not None:
        out["force"] = check_signal(signals.force.values, step, "force", config, signals.force.valid)
    if signals.us is not None:
        out["us"] = check_signal(signals.us.values, step, "us", config, signals.us.valid)
    return out


def signals_agreement(
    signals: SessionSignals, config: SignalCheckConfig | None = None
) -> SignalAgreement | None:
    """Whether the session's force and ultrasound signals share a pattern (`quality.check_agreement`);
    None without both. Acted on only where both were filtered as the `spatial` preset filters (the chains
    its threshold was set against)."""
    if signals.force is None or signals.us is None:
        return None
    return check_agreement(
        signals.force.values,
        signals.us.values,
        signals.grid.step_mm,
        config,
        force_valid=signals.force.valid,
        us_valid=signals.us.valid,
        acted_on=_chain(signals.settings) == _chain(SignalSettings.preset(AGREEMENT_PRESET)),
    )


def _chain(settings: SignalSettings) -> tuple[object, ...]:
    """What shapes the noise of both signals along the grid: each filter's domain, units and cut-offs."""
    f, u = settings.force, settings.us
    return (
        f.domain,
        f.normalised,
        f.drift_cutoff,
        f.lowpass_cutoff,
        u.domain,
        u.normalised,
        u.lowpass_cutoff,
    )


def inspect_force_convention(
    session: Session, convention: ConventionChoice = "auto"
) -> ConventionDecision | str:
    """`session_force_convention` with the default signal settings' force filter, or why it cannot be
    decided (no pose or wrench, too little force) as a sentence."""
    try:
        return session_force_convention(session, SignalSettings().force, convention=convention)
    except SignalError as exc:
        return str(exc)

"""The conditions a model bundle was trained on, and whether a recording lies inside them.

A localiser trained on scans with 32–42 mm between vertebrae, at 20 mm/s, on 128 × 96 px frames has never
seen a phantom with an 18 mm period or a scan at 5 mm/s; its answer there is an extrapolation. A bundle
records the ranges its training sessions covered (`TrainedRanges`, in bundle.json); `analyze` measures the
same figures on the recording (`ScanFigures`) and warns for each outside its range by more than the
tolerance (`range_warnings`).

The figures of one scan:
* vertebral period [mm]: training sessions: the median centre-to-centre distance of neighbouring labelled
  lumbar levels; a recording: the dominant period of its informative signals (`signals.quality`), the
  quantity a localiser responds to, since a recording usually has no labels (with no informative signal,
  its labels where it has them);
* scan speed [mm/s]: the mean speed along the spine over the middle 90 % of the scanned range (the pose);
* frame size [px]: width and height of the ultrasound frames (none for a recorded probability stream);
* scan length [mm]: the extent of the probe positions along the spine axis.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, SchemaError, SignalError
from ..io import Labels, PoseTrack, Session, open_session
from ..levels.scheme import lumbar_extents
from ..signals.grid import SpineAxis, cruise_speed_mm_s, fit_spine_axis, position_along_mm
from ..signals.session import SessionSignals

FIGURES: dict[str, tuple[str, str]] = {
    "vertebral_period_mm": ("vertebral period", "mm"),
    "speed_mm_s": ("scan speed", "mm/s"),
    "frame_width_px": ("frame width", "px"),
    "frame_height_px": ("frame height", "px"),
    "scan_length_mm": ("scan length", "mm"),
}
"""Each figure: its name in messages and its unit."""


@dataclass(frozen=True)
class ScanFigures:
    """What one scan measures (see the module docstring); None where it cannot be measured."""

    vertebral_period_mm: float | None = None
    speed_mm_s: float | None = None
    frame_width_px: float | None = None
    frame_height_px: float | None = None
    scan_length_mm: float | None = None
    period_source: str = ""
    """Where the period comes from: 'labels' or the signal whose dominant period it is."""

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def label_spacing_mm(labels: Labels | None) -> float | None:
    """Median centre-to-centre distance [mm] of neighbouring labelled lumbar levels; None with fewer than
    two levels or levels without mm extents."""
    if labels is None:
        return None
    try:
        extents = lumbar_extents(labels)
    except SchemaError:
        return None
    centres = [(start + end) / 2.0 for _, start, end in extents]
    return float(np.median(np.diff(centres))) if len(centres) >= 2 else None


def scan_figures(
    session: Session,
    signals: SessionSignals | None = None,
    period_mm: float | None = None,
    period_source: str = "",
) -> ScanFigures:
    """The figures of `session`; `period_mm` given (e.g. a dominant period) or else from its labels.

    `signals`: what `analyze` made of the session; its spine axis gives the scan length and its force signal
    the scan speed (the force filter's cruise speed: the pose's, along the same axis), so neither is
    computed again. Without them the axis is fitted to the pose, and without a force signal the speed is
    measured on the pose."""
    if period_mm is None:
        period_mm = label_spacing_mm(session.labels)
        period_source = "labels" if period_mm is not None else ""
    speed: float | None = None
    length: float | None = None
    axis = signals.axis if signals is not None else _spine_axis(session)
    if axis is not None and session.pose is not None:
        carried = _force_speed(signals)
        value = _pose_speed(session.pose, axis) if carried is None else carried
        speed = value if np.isfinite(value) else None
        length = axis.span_mm
    width = height = None
    frames = session.frames
    if frames is not None and len(frames) > 0 and frames.shape is not None and len(frames.shape) >= 2:
        height, width = float(frames.shape[0]), float(frames.shape[1])
    return ScanFigures(period_mm, speed, width, height, length, period_source)


def _spine_axis(session: Session) -> SpineAxis | None:
    """The spine axis fitted to the session's pose; None without a pose or when the probe does not move."""
    if session.pose is None:
        return None
    try:
        return fit_spine_axis(session.pose)
    except SignalError:
        return None


def _force_speed(signals: SessionSignals | None) -> float | None:
    """The cruise speed [mm/s] the force signal was filtered at; None without a force signal."""
    if signals is None or signals.force is None:
        return None
    value = (signals.force.config.get("effective") or {}).get("cruise_speed_mm_s")
    return None if value is None else float(value)


def _pose_speed(pose: PoseTrack, axis: SpineAxis) -> float:
    """The cruise speed [mm/s] of the pose along `axis` (NaN with fewer than two finite positions)."""
    s = position_along_mm(axis, pose, pose.t_ns)
    ok = np.isfinite(s)
    return cruise_speed_mm_s(pose.t_ns[ok], s[ok]) if int(ok.sum()) >= 2 else float("nan")


@dataclass(frozen=True)
class TrainedRanges:
    """Per figure of `ScanFigures`, the (lowest, highest) value over the training sessions; None where no
    training session measured it."""

    vertebral_period_mm: tuple[float, float] | None = None
    speed_mm_s: tuple[float, float] | None = None
    frame_width_px: tuple[float, float] | None = None
    frame_height_px: tuple[float, float] | None = None
    scan_length_mm: tuple[float, float] | None = None
    n_sessions: int = 0
    notes: dict[str, str] = field(
        default_factory=lambda: {
            "vertebral_period_mm": "median centre-to-centre distance of neighbouring labelled levels",
            "speed_mm_s": "mean speed over the middle 90 % of the scanned range, from the pose",
            "scan_length_mm": "extent of the probe positions along the spine axis",
        }
    )

    @classmethod
    def covering(cls, figures: Iterable[ScanFigures]) -> TrainedRanges:
        """The ranges covered by the figures of the training sessions."""
        rows = list(figures)
        values: dict[str, tuple[float, float] | None] = {}
        for name in FIGURES:
            seen = [float(v) for r in rows if (v := getattr(r, name)) is not None and np.isfinite(v)]
            values[name] = (min(seen), max(seen)) if seen else None
        return cls(**values, n_sessions=len(rows))  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {name: list(r) if (r := getattr(self, name)) else None for name in FIGURES}
        return out | {"n_sessions": self.n_sessions, "notes": dict(self.notes)}

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> TrainedRanges:
        try:
            values: dict[str, Any] = {}
            for name in FIGURES:
                r = doc.get(name)
                values[name] = None if r is None else (float(r[0]), float(r[1]))
            notes = {str(k): str(v) for k, v in (doc.get("notes") or {}).items()}
            return cls(**values, n_sessions=int(doc.get("n_sessions", 0)), notes=notes)
        except (TypeError, ValueError, IndexError, AttributeError) as exc:
            raise ConfigError(f"unusable trained ranges {doc!r}: {exc}") from exc


def ranges_of_sessions(paths: Iterable[str | Path]) -> TrainedRanges:
    """The ranges covered by the recordings at `paths` (their labels give the period)."""
    return TrainedRanges.covering(scan_figures(open_session(p)) for p in paths)


@dataclass(frozen=True)
class RangeCheckConfig:
    """How far outside a trained range a figure may lie before `analyze` warns: a share of the range's
    bound (0.15: 15 % below the lowest or above the highest trained value)."""

    tolerance: float = 0.15

    def __post_init__(self) -> None:
        if not self.tolerance >= 0:
            raise ConfigError(f"the range tolerance must be ≥ 0, got {self.tolerance!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"tolerance": self.tolerance}


def _fmt(value: float, unit: str) -> str:
    return f"{value:.0f} {unit}" if unit == "px" else f"{value:.1f} {unit}"


def range_warnings(
    figures: ScanFigures, ranges: TrainedRanges | None, config: RangeCheckConfig | None = None
) -> list[str]:
    """One warning per figure of the recording outside its trained range (beyond the tolerance), naming
    the figure and the range; one saying so when the bundle records no ranges."""
    config = config or RangeCheckConfig()
    if ranges is None:
        return ["trained ranges unknown: the model bundle does not record the conditions it was trained on"]
    out = []
    for name, (label, unit) in FIGURES.items():
        value, trained = getattr(figures, name), getattr(ranges, name)
        if value is None or trained is None:
            continue
        lo, hi = trained
        if lo * (1 - config.tolerance) <= value <= hi * (1 + config.tolerance):
            continue
        where = (
            f" ({figures.period_source})" if name == "vertebral_period_mm" and figures.period_source else ""
        )
        span = _fmt(lo, unit) if lo == hi else f"{_fmt(lo, unit).split()[0]}–{_fmt(hi, unit)}"
        out.append(
            f"{label} {_fmt(value, unit)}{where} is outside the trained range {span} "
            f"(tolerance {100 * config.tolerance:.0f} %): the models extrapolate here"
        )
    return out

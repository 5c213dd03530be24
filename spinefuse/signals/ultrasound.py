"""The ultrasound signal: per-frame vertebra probabilities → low-pass → a 1D signal on the spatial grid.

Pipeline (the paper's): the probability of each frame, low-passed with a 2nd-order Butterworth at 0.3 Hz,
resampled on the grid along the spine. Filter semantics are those of `signals.filters` (one place): the
cut-off is where one pass has gain 1/√2; zero-phase (`sosfiltfilt`, offline) the gain there is 0.5,
causal (`sosfilt`, online) 1/√2 with a lag.

* `domain='time'` (the paper): the probabilities are put on a uniform time base on the frame clock
  (irregular frame times resampled linearly, frame drops bridged by interpolation), filtered there, then
  resampled on the grid with `grid.resample` (mean per cell, linear through the cell means).
* `domain='space'`: resampled on the grid first, then filtered along it (cut-off in cycles/mm).
* `normalised=True`: the cut-off is a fraction of a Nyquist frequency (`butter`'s Wn): in time, of the
  frame clock; in space, of an equally spaced position grid with one point per frame (what `smooth()` in
  mariatirindelli/FacetJointNavigation filters: Wn = 0.05, zero phase, the 'authors-code' preset).

Frame drops up to `max_bridge_s` are bridged; grid cells reached only across longer holes are invalid (NaN in
`values`, False in `valid`), as are cells beyond the scanned range.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, Int64Array
from ..checks import check_option
from ..config import Config
from ..errors import ConfigError, SignalError
from ..io.session import ScalarTrack, Session
from ..paper import AUTHORS_US_FILTER, US_FILTER
from .filters import FilterDomain, check_filter_settings, cutoff_unit, lowpass
from .grid import (
    SpatialGrid,
    SpineAxis,
    cruise_speed_mm_s,
    fit_spine_axis,
    make_grid,
    position_along_mm,
    resample,
)

if TYPE_CHECKING:
    from ..models.scoring import FrameScores

Source = Literal["frames", "precomputed"]


@dataclass(frozen=True)
class UltrasoundFilterConfig(Config):
    """How the probability stream is low-passed. Presets: `paper`, `paper-causal`, `authors-code`, `spatial`.

    `lowpass_cutoff` is in Hz for `domain='time'`, in cycles/mm for `domain='space'`, and a fraction of the
    Nyquist frequency with `normalised=True` (see the module docstring). Recorded with its `cutoff_unit`.
    """

    DICT_EXTRA: ClassVar[tuple[str, ...]] = ("cutoff_unit",)

    name: str = "paper"
    domain: FilterDomain = "time"
    lowpass_cutoff: float = US_FILTER.lowpass_cutoff
    """Cut-off of the low-pass [Hz | cycles/mm | × Nyquist]."""
    order: int = US_FILTER.order
    zero_phase: bool = True
    """True: `sosfiltfilt` (offline, no shift, gain 0.5 at the cut-off); False: causal (1/√2, lag)."""
    normalised: bool = False
    time_step_s: float | None = None
    """Step [s] of the uniform time base ('time' domain); None: the median frame interval."""
    max_bridge_s: float = 0.5
    """Frame drops up to this long [s] are bridged by interpolation; cells only reached across longer are
    invalid."""
    stride: int = 1
    """Frames were scored every `stride`-th, the rest interpolated by the scorer (recorded here)."""
    note: str = ""

    PRESETS: ClassVar[tuple[str, ...]] = ("paper", "paper-causal", "authors-code", "spatial")

    def __post_init__(self) -> None:
        check_filter_settings(
            "ultrasound", self.domain, self.normalised, self.order, lowpass_cutoff=self.lowpass_cutoff
        )
        if self.time_step_s is not None and not self.time_step_s > 0:
            raise ConfigError(f"time_step_s must be positive, got {self.time_step_s!r}")
        if self.stride < 1:
            raise ConfigError(f"stride must be at least 1, got {self.stride}")

    @property
    def cutoff_unit(self) -> str:
        return cutoff_unit(self.domain, self.normalised)

    @classmethod
    def preset(cls, name: str) -> UltrasoundFilterConfig:
        """A named preset (see the module docstring and each preset's `note`)."""
        check_option("ultrasound filter preset", name, cls.PRESETS)
        if name == "paper":
            return cls(
                note="Paper: 2nd-order Butterworth low-pass 0.3 Hz on the frame clock, zero-phase offline."
            )
        if name == "paper-causal":
            return cls(
                name=name,
                zero_phase=False,
                note="The paper's 0.3 Hz low-pass applied causally (sosfilt), as an online system would.",
            )
        if name == "authors-code":
            return cls(
                name=name,
                domain="space",
                lowpass_cutoff=AUTHORS_US_FILTER.lowpass_cutoff,
                order=AUTHORS_US_FILTER.order,
                normalised=AUTHORS_US_FILTER.normalised,
                note="mariatirindelli/FacetJointNavigation: probabilities interpolated on an equally spaced "
                "position grid with one point per frame, then butter(2, 0.05) + filtfilt.",
            )
        return cls(
            name=name,
            domain="space",
            lowpass_cutoff=1.0 / 15.0,
            note="Cut-off fixed along the spine (1/15 cycles/mm, as the force 'spatial' preset), so the "
            "scan speed does not move it.",
        )


@dataclass(frozen=True, eq=False)
class UltrasoundSignal:
    """The ultrasound signal on a grid.

    `values`: the low-passed vertebra probability (NaN where not valid); `raw`: the unfiltered probability on
    the grid; `config`: the filter config plus the cut-off that ran in Hz and cycles/mm; `source`: 'frames'
    (scored by spinefuse) or 'precomputed' (a probability stream recorded with the session).
    """

    grid: SpatialGrid
    values: FloatArray
    raw: FloatArray
    valid: BoolArray
    config: dict[str, Any]
    source: Source
    bridged_fraction: float
    """Fraction of grid cells whose probability was interpolated across a frame drop."""
    warnings: list[str] = field(default_factory=list)

    @property
    def positions_mm(self) -> FloatArray:
        return self.grid.positions_mm

    def __len__(self) -> int:
        return self.grid.n


def as_grid(grid: SpatialGrid | npt.ArrayLike) -> SpatialGrid:
    """`grid` itself, or the `SpatialGrid` of equally spaced positions [mm]."""
    if isinstance(grid, SpatialGrid):
        return grid
    x = np.asarray(grid, dtype=np.float64).ravel()
    if len(x) < 2 or not np.all(np.isfinite(x)):
        raise ConfigError("grid positions must be at least two finite values [mm]")
    step = float((x[-1] - x[0]) / (len(x) - 1))
    if step <= 0 or np.max(np.abs(np.diff(x) - step)) > 1e-6 * max(1.0, step):
        raise ConfigError("grid positions must be equally spaced and increasing (a SpatialGrid)")
    return SpatialGrid(float(x[0]), step, len(x))


def _clean(
    t_ns: npt.ArrayLike, probability: npt.ArrayLike, s_at_t_mm: npt.ArrayLike
) -> tuple[Int64Array, FloatArray, FloatArray]:
    """Finite samples sorted by time, one per time stamp (duplicates averaged)."""
    t = np.asarray(t_ns, dtype=np.int64).ravel()
    p = np.asarray(probability, dtype=np.float64).ravel()
    s = np.asarray(s_at_t_mm, dtype=np.float64).ravel()
    if not len(t) == len(p) == len(s):
        raise ConfigError(
            f"t_ns, probability and s_at_t_mm need one value per frame, got {len(t)}, {len(p)}, {len(s)}"
        )
    keep = np.isfinite(p) & np.isfinite(s)
    order = np.argsort(t[keep], kind="stable")
    t, p, s = t[keep][order], p[keep][order], s[keep][order]
    unique, counts = np.unique(t, return_counts=True)
    if len(unique) < len(t):
        groups = np.repeat(np.arange(len(unique)), counts)
        p = np.bincount(groups, weights=p) / counts
        s = np.bincount(groups, weights=s) / counts
        t = unique
    if len(t) < 2:
        raise SignalError(f"the ultrasound signal needs at least 2 frames with finite values, got {len(t)}")
    return t, p, s


def _uniform(t_ns: Int64Array, dt_ns: int, max_bridge_s: float) -> tuple[Int64Array, BoolArray, BoolArray]:
    """A uniform time base over `t_ns` and, per uniform sample, whether it lies in a hole between frames
    that is bridged (longer than two steps, up to `max_bridge_s`) or too long to bridge."""
    start = int(t_ns[0])
    t_u = start + dt_ns * np.arange((int(t_ns[-1]) - start) // dt_ns + 1, dtype=np.int64)
    j = np.clip(np.searchsorted(t_ns, t_u, side="right"), 1, len(t_ns) - 1)
    hole = t_ns[j] - t_ns[j - 1]
    in_hole = hole > 2 * dt_ns
    long_hole = hole > max_bridge_s * 1e9
    return t_u, in_hole & ~long_hole, in_hole & long_hole


def ultrasound_signal(
    t_ns: npt.ArrayLike,
    probability: npt.ArrayLike,
    s_at_t_mm: npt.ArrayLike,
    grid: SpatialGrid | npt.ArrayLike,
    config: UltrasoundFilterConfig | None = None,
    *,
    source: Source = "frames",
) -> UltrasoundSignal:
    """The ultrasound signal on `grid` from per-frame probabilities.

    `t_ns`: frame times [ns] on the frame clock; `probability`: vertebra probability per frame; `s_at_t_mm`:
    position along the spine [mm] at each frame time (`grid.position_along_mm`); `grid`: a `SpatialGrid` or
    its equally spaced positions [mm]. Frames with a non-finite probability or position count as dropped.
    """
    config = config or UltrasoundFilterConfig.preset("paper")
    grid = as_grid(grid)
    t, p, s = _clean(t_ns, probability, s_at_t_mm)
    dt_ns = round(config.time_step_s * 1e9) if config.time_step_s else int(np.median(np.diff(t)))
    if dt_ns <= 0:
        raise SignalError("frame time stamps do not advance")
    t_u, bridged_u, masked_u = _uniform(t, dt_ns, config.max_bridge_s)
    rel = (t_u - t[0]).astype(np.float64)
    known = (t - t[0]).astype(np.float64)
    p_u = np.interp(rel, known, p)
    s_u = np.interp(rel, known, s)
    rate_hz = 1e9 / dt_ns
    raw = resample(s_u, p_u, grid)
    valid = (resample(s_u, (~masked_u).astype(np.float64), grid) >= 0.5) & np.isfinite(raw)
    bridged = resample(s_u, bridged_u.astype(np.float64), grid) >= 0.5
    if not np.any(valid):
        raise SignalError("no grid cell has valid ultrasound samples")
    speed = cruise_speed_mm_s(t, s)
    if config.domain == "time":
        cut_hz = config.lowpass_cutoff * rate_hz / 2 if config.normalised else config.lowpass_cutoff
        cut_mm = cut_hz / speed
        filtered = resample(
            s_u, lowpass(p_u, cut_hz, rate_hz, order=config.order, zero_phase=config.zero_phase), grid
        )
        filter_rate, unit = rate_hz, "Hz"
    else:
        if config.normalised:  # one point per frame over the scanned range, as the authors' code
            ref_step = float(np.ptp(s)) / max(len(s) - 1, 1)
            cut_mm = config.lowpass_cutoff * 0.5 / ref_step
        else:
            cut_mm = config.lowpass_cutoff
        cut_hz = cut_mm * speed
        x = np.interp(grid.positions_mm, grid.positions_mm[valid], raw[valid])
        filtered = lowpass(x, cut_mm, 1.0 / grid.step_mm, order=config.order, zero_phase=config.zero_phase)
        filter_rate, unit = 1.0 / grid.step_mm, "samples/mm"
    valid &= np.isfinite(filtered)
    record = config.to_dict() | {
        "effective": {
            "filter_rate": filter_rate,
            "filter_rate_unit": unit,
            "frame_rate_hz": rate_hz,
            "lowpass_cutoff_hz": cut_hz,
            "lowpass_cutoff_cycles_per_mm": cut_mm,
            "cruise_speed_mm_s": speed,
        },
        "grid": grid.to_dict(),
    }
    return UltrasoundSignal(
        grid=grid,
        values=np.where(valid, filtered, np.nan),
        raw=np.where(valid, raw, np.nan),
        valid=valid,
        config=record,
        source=source,
        bridged_fraction=float(np.mean(bridged & valid)),
    )


def ultrasound_signal_from_track(
    track: ScalarTrack,
    s_at_t_mm: npt.ArrayLike,
    grid: SpatialGrid | npt.ArrayLike,
    config: UltrasoundFilterConfig | None = None,
) -> UltrasoundSignal:
    """The ultrasound signal from a precomputed per-frame probability stream (e.g. `session.probability`).

    `s_at_t_mm`: position along the spine [mm] at each of the track's time stamps.
    """
    signal = ultrasound_signal(track.t_ns, track.values, s_at_t_mm, grid, config, source="precomputed")
    out = np.asarray(track.values, dtype=np.float64)
    outside = int(np.sum(np.isfinite(out) & ((out < 0) | (out > 1))))
    warnings = [f"{outside} probability value(s) of {track.name!r} lie outside [0, 1]"] if outside else []
    return replace(
        signal, config=signal.config | {"track": track.name, "topic": track.topic}, warnings=warnings
    )


def ultrasound_signal_from_scores(
    scores: FrameScores,
    s_at_frame_mm: npt.ArrayLike,
    grid: SpatialGrid | npt.ArrayLike,
    config: UltrasoundFilterConfig | None = None,
) -> UltrasoundSignal:
    """The ultrasound signal from `score_frames` output; the scorer's stride is recorded in the config.

    `s_at_frame_mm`: position along the spine [mm] at every frame time (`scores.frame_t_ns`).
    """
    config = replace(config or UltrasoundFilterConfig.preset("paper"), stride=scores.stride)
    signal = ultrasound_signal(scores.frame_t_ns, scores.per_frame(), s_at_frame_mm, grid, config)
    return replace(signal, config=signal.config | {"scoring": scores.config, "model": scores.model})


def session_ultrasound_signal(
    session: Session,
    scores: FrameScores | None = None,
    grid: SpatialGrid | None = None,
    config: UltrasoundFilterConfig | None = None,
    axis: SpineAxis | None = None,
) -> UltrasoundSignal:
    """The ultrasound signal of `session`: from `scores` of its frames when given, else from the session's
    recorded probability stream. `grid` defaults to 1 mm over the scanned range, `axis` to the fitted one."""
    if session.pose is None:
        raise SignalError(
            f"{session.source}: no probe pose; the ultrasound signal needs positions along the scan"
        )
    axis = axis or fit_spine_axis(session.pose)
    grid = grid or make_grid(position_along_mm(axis, session.pose, session.pose.t_ns))
    if scores is not None:
        s = position_along_mm(axis, session.pose, scores.frame_t_ns)
        return ultrasound_signal_from_scores(scores, s, grid, config)
    if session.probability is None:
        raise SignalError(
            f"{session.source}: no recorded probability stream; score the frames first (models.scoring)"
        )
    track = session.probability
    return ultrasound_signal_from_track(
        track, position_along_mm(axis, session.pose, track.t_ns), grid, config
    )

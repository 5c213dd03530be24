"""The force signal: the tangential (along-spine) contact force, filtered, normalised, on the spatial grid.

Pipeline (the paper's): take the force component along the scan direction; remove the drift (start/stop
friction build-up, thermal drift) by subtracting a 2nd-order Butterworth low-pass; low-pass the result;
resample on the grid; normalise to [0, 1]. The filters and their semantics (cut-off, zero-phase or causal,
time or space domain, normalised cut-offs) are those of `signals.filters`, shared with the ultrasound
signal. `domain='time'` filters over the whole recording on a uniform time base (so start and stop
transients are part of the drift the first stage removes); `ForceFilterConfig` gives the cut-offs.

Gaps: missing or non-finite wrench samples are interpolated on the uniform time base before filtering
(never NaN into a filter); holes up to `max_bridge_s` count as bridged, longer ones are masked on the grid
after filtering (NaN in `values`, False in `valid`).

Its parts: `signals.force_config` (the filter config and its presets), `signals.tangential` (the force along
the scan direction), `signals.force_convention` (that force on a uniform time base, and its sign
convention), `signals.robust` (spikes, transients, percentile normalisation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..arrays import BoolArray, FloatArray
from ..errors import SignalError
from ..io.session import Session
from .convention import ConventionChoice, ConventionConfig, ConventionDecision
from .filters import band_filter
from .force_config import ForceFilterConfig
from .force_convention import along_travel, force_convention
from .grid import (
    SpatialGrid,
    SpineAxis,
    cruise_speed_mm_s,
    fit_spine_axis,
    make_grid,
    position_along_mm,
    resample,
)
from .robust import despike, hold_transients, robust_normalise


@dataclass(frozen=True, eq=False)
class ForceSignal:
    """The force signal on a grid.

    `values` in [0, 1] (NaN where masked), `filtered_n` before normalisation [N], `raw_n` the unfiltered
    tangential force [N], `valid` False over long wrench gaps, `bridged_fraction` the fraction of grid cells
    whose force was interpolated over a short gap, `config` the filter config plus the cut-offs that ran.
    """

    grid: SpatialGrid
    values: FloatArray
    raw_n: FloatArray
    filtered_n: FloatArray
    valid: BoolArray
    config: dict[str, Any]
    description: str
    bridged_fraction: float
    axis: SpineAxis
    convention: ConventionDecision | None = None
    """How the sign of the along-travel force was decided (`signals.convention`)."""
    warnings: list[str] = field(default_factory=list)


def _effective_cutoffs(
    config: ForceFilterConfig,
    rate: float,
    grid: SpatialGrid,
    n_wrench: int,
    duration_s: float,
    span_mm: float,
    speed_mm_s: float,
) -> tuple[float, float, dict[str, Any]]:
    """The drift and low-pass cut-offs that run, in the filter's unit (Hz for 'time', cycles/mm for
    'space'), and a record of them in both units (converted at the cruise speed)."""
    if config.domain == "time":
        nyquist = rate / 2.0
        drift_hz = config.drift_cutoff * nyquist if config.normalised else config.drift_cutoff
        low_hz = config.lowpass_cutoff * nyquist if config.normalised else config.lowpass_cutoff
        drift_mm, low_mm = drift_hz / speed_mm_s, low_hz / speed_mm_s
        drift, low, filter_rate, unit = drift_hz, low_hz, rate, "Hz"
    else:
        if config.normalised:
            n_ref = round(duration_s * config.pairing_rate_hz) + 1 if config.pairing_rate_hz else n_wrench
            ref_step = span_mm / max(n_ref - 1, 1)
            drift_mm = config.drift_cutoff * 0.5 / ref_step
            low_mm = config.lowpass_cutoff * 0.5 / ref_step
        else:
            drift_mm, low_mm = config.drift_cutoff, config.lowpass_cutoff
        drift_hz, low_hz = drift_mm * speed_mm_s, low_mm * speed_mm_s
        drift, low, filter_rate, unit = drift_mm, low_mm, 1.0 / grid.step_mm, "samples/mm"
    record: dict[str, Any] = {
        "filter_rate": filter_rate,
        "filter_rate_unit": unit,
        "drift_cutoff_hz": drift_hz,
        "lowpass_cutoff_hz": low_hz,
        "drift_cutoff_cycles_per_mm": drift_mm,
        "lowpass_cutoff_cycles_per_mm": low_mm,
        "cruise_speed_mm_s": speed_mm_s,
    }
    return drift, low, record


def _normalise(x: FloatArray, valid: BoolArray) -> tuple[FloatArray, str | None]:
    """Min-max over the valid cells (the non-robust normalisation)."""
    out = np.full(len(x), np.nan)
    lo, hi = float(np.min(x[valid])), float(np.max(x[valid]))
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        out[valid] = 0.0
        return out, "the filtered force is constant over the grid; normalised to 0"
    out[valid] = (x[valid] - lo) / (hi - lo)
    return out, None


def force_signal(
    session: Session,
    grid: SpatialGrid | None = None,
    config: ForceFilterConfig | None = None,
    axis: SpineAxis | None = None,
    *,
    sensor_yaw_deg: float | None = None,
    convention: ConventionChoice = "auto",
    convention_config: ConventionConfig | None = None,
) -> ForceSignal:
    """The force signal of `session` on `grid` (default: 1 mm over the scanned range) with `config`
    (default: the `paper` preset). `axis` defaults to `fit_spine_axis(session.pose)`; `sensor_yaw_deg`
    (default: the metadata's `sensor.mounting_yaw_deg`, if any) is passed to `tangential_component`.

    The projected along-travel force is brought to the reaction convention (`signals.convention`:
    `convention` 'auto' decides from the recording, unless its metadata declares one; 'reaction' or
    'applied' declares it) before filtering. With `config.robust`, spikes are removed, the transients
    outside the steady-contact phase are held, and normalisation uses the steady phase's percentiles
    (clipped to [0, 1]); otherwise min-max over the valid grid cells.
    """
    config = config or ForceFilterConfig.preset("paper")
    pose, wrench = session.pose, session.wrench
    if pose is None:
        raise SignalError(f"{session.source}: no probe pose; the force signal needs positions along the scan")
    if wrench is None:
        raise SignalError(f"{session.source}: no wrench stream; the force signal needs forces")
    axis = axis or fit_spine_axis(pose)
    if grid is None:
        grid = make_grid(position_along_mm(axis, pose, pose.t_ns))
    along = along_travel(session, pose, wrench, axis, config, sensor_yaw_deg)
    t_w, t_u, x_u, normal_u, s_u, steady = (
        along.t_w,
        along.t_u,
        along.x_u,
        along.normal_u,
        along.s_u,
        along.steady,
    )
    bridged_u, masked_u, rate, description = along.bridged_u, along.masked_u, along.rate, along.description
    sensor_yaw_deg = along.sensor_yaw_deg
    decision = force_convention(
        t_u,
        x_u,
        normal_u,
        s_u,
        steady,
        grid,
        config.selection_band_mm,
        declared=convention,
        metadata=session.metadata,
        config=convention_config,
    )
    x_u = decision.sign * x_u
    raw = resample(s_u, x_u, grid)
    robust_record: dict[str, Any] = {"robust": config.robust, "steady": steady.to_dict()}
    if config.robust:
        spikes = 0
        if config.despike_sigma is not None:
            x_u, spikes = despike(x_u, round(config.despike_window_s * rate), config.despike_sigma)
        x_u = hold_transients(x_u, t_u, steady, config.steady.settle_s)
        robust_record["spikes_replaced"] = spikes
    valid = (resample(s_u, (~masked_u).astype(np.float64), grid) >= 0.5) & np.isfinite(raw)
    bridged = resample(s_u, bridged_u.astype(np.float64), grid) >= 0.5
    steady_grid = (resample(s_u, steady.mask.astype(np.float64), grid) >= 0.5) & valid
    if not np.any(valid):
        raise SignalError(f"{session.source}: no grid cell has valid force samples")
    s_pose = position_along_mm(axis, pose, pose.t_ns)
    finite_pose = np.isfinite(s_pose)
    speed = cruise_speed_mm_s(pose.t_ns[finite_pose], s_pose[finite_pose])
    duration_s = (int(t_w[-1]) - int(t_w[0])) * 1e-9
    drift, low, effective = _effective_cutoffs(config, rate, grid, len(t_w), duration_s, axis.span_mm, speed)
    if config.domain == "time":
        filtered_u = band_filter(x_u, drift, low, rate, order=config.order, zero_phase=config.zero_phase)
        filtered = resample(s_u, filtered_u, grid)
    else:
        on_grid = resample(s_u, x_u, grid)
        finite = np.isfinite(on_grid)
        x = np.interp(grid.positions_mm, grid.positions_mm[finite], on_grid[finite])
        filtered = band_filter(
            x, drift, low, 1.0 / grid.step_mm, order=config.order, zero_phase=config.zero_phase
        )
    valid &= np.isfinite(filtered)
    warnings = list(decision.warnings)
    if config.robust:
        values, scale, warning = robust_normalise(filtered, valid, steady_grid & valid, config.percentiles)
        robust_record["normalisation"] = {"method": "percentiles", "percentiles": list(config.percentiles)}
        robust_record["normalisation"] |= scale
        robust_record["steady_grid_fraction"] = float(np.mean(steady_grid))
        if not steady.found:
            warnings.append(
                "no steady-contact phase found (speed and normal force never steady long enough): the force "
                "was normalised over the whole scan"
            )
    else:
        values, warning = _normalise(filtered, valid)
        robust_record["normalisation"] = {"method": "min-max"}
    if warning:
        warnings.append(warning)
    masked = ~valid
    raw = np.where(valid, raw, np.nan)
    filtered = np.where(valid, filtered, np.nan)
    bridged_fraction = float(np.mean(bridged & valid))
    record = config.to_dict() | {
        "effective": effective,
        "grid": grid.to_dict(),
        "axis": axis.to_dict(),
        "sensor_yaw_deg": sensor_yaw_deg,
        "convention": decision.to_dict(),
        "ran": robust_record,
    }
    if config.robust:
        what = (
            f"robust: {robust_record['spikes_replaced']} spike(s) replaced, "
            + (
                f"{1.0 - steady.fraction:.0%} of the recording outside steady contact held"
                if steady.found
                else "no steady phase found"
            )
            + f", scaled by the {config.percentiles[0]:g}-{config.percentiles[1]:g} percentiles "
            f"and clipped ({robust_record['normalisation']['clipped_fraction']:.1%} of the grid)"
        )
    else:
        what = "min-max normalised"
    summary = (
        f"{description}; convention {decision.summary()}; filter '{config.name}' ({config.domain} domain, "
        f"{'zero-phase sosfiltfilt' if config.zero_phase else 'causal sosfilt'}); {what}; "
        f"{bridged_fraction:.1%} of the grid bridged over short gaps, {float(np.mean(masked)):.1%} masked"
    )
    return ForceSignal(
        grid=grid,
        values=values,
        raw_n=raw,
        filtered_n=filtered,
        valid=valid,
        config=record,
        description=summary,
        bridged_fraction=bridged_fraction,
        axis=axis,
        convention=decision,
        warnings=warnings,
    )

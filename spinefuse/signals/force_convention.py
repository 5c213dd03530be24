"""The along-travel force of a session on a uniform time base, and the force convention decided from it.

`along_travel` projects the wrench on the spine axis (`signals.tangential`), puts it and the normal force on
a uniform time base (short holes bridged, longer ones masked) and finds the steady-contact phase: what both
the force signal and its sign convention start from. `force_convention` weighs the friction and lag evidence
of `signals.convention` over that phase against what was declared.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..arrays import BoolArray, FloatArray, Int64Array
from ..errors import SignalError
from ..io.session import PoseTrack, Session, WrenchTrack
from .contact import SteadyContact, steady_contact
from .convention import (
    ConventionChoice,
    ConventionConfig,
    ConventionDecision,
    Evidence,
    decide,
    declared_in_metadata,
    friction_evidence,
    lag_evidence,
)
from .filters import band_filter
from .force_config import ForceFilterConfig
from .grid import SpatialGrid, SpineAxis, fit_spine_axis, make_grid, position_along_mm, resample
from .tangential import metadata_sensor_yaw_deg, tangential_component


def _uniform(
    t_ns: Int64Array, x: FloatArray, max_bridge_s: float
) -> tuple[Int64Array, FloatArray, BoolArray, BoolArray, float]:
    """`x` on a uniform time base at the median sample period over the wrench's span: interpolated values,
    masks of samples in holes bridged (≤ `max_bridge_s`) and in longer holes, and the rate [Hz]."""
    finite = np.isfinite(x)
    tf, xf = t_ns[finite], x[finite]
    dt_ns = int(np.median(np.diff(t_ns))) if len(t_ns) > 1 else 0
    if dt_ns <= 0:
        raise SignalError("wrench time stamps do not advance")
    start, stop = int(t_ns[0]), int(t_ns[-1])
    t_u = start + dt_ns * np.arange((stop - start) // dt_ns + 1, dtype=np.int64)
    values = np.interp((t_u - start).astype(np.float64), (tf - start).astype(np.float64), xf)
    # the hole a uniform sample sits in: the span between the finite samples around it
    j = np.searchsorted(tf, t_u, side="right")
    prev = np.where(j > 0, tf[np.clip(j - 1, 0, len(tf) - 1)], start - dt_ns)
    nxt = np.where(j < len(tf), tf[np.clip(j, 0, len(tf) - 1)], stop + dt_ns)
    hole_ns = nxt - prev
    in_hole = hole_ns > 2 * dt_ns
    long_hole = hole_ns > max_bridge_s * 1e9
    return t_u, values, in_hole & ~long_hole, in_hole & long_hole, 1e9 / dt_ns


def _on_grid(s_u: FloatArray, x_u: FloatArray, grid: SpatialGrid) -> FloatArray:
    """`x_u` on `grid`, linear across the cells no sample reached (as it is with fewer than two reached)."""
    raw = resample(s_u, x_u, grid)
    finite = np.isfinite(raw)
    if int(finite.sum()) < 2:
        return raw
    return np.interp(grid.positions_mm, grid.positions_mm[finite], raw[finite])


def force_convention(
    t_u: Int64Array,
    along_u: FloatArray,
    normal_u: FloatArray,
    s_u: FloatArray,
    steady: SteadyContact,
    grid: SpatialGrid,
    band_mm: tuple[float, float],
    *,
    declared: ConventionChoice = "auto",
    metadata: dict[str, Any] | None = None,
    config: ConventionConfig | None = None,
) -> ConventionDecision:
    """The convention of the projected along-travel force `along_u` [N] (uniform time base `t_u`), from
    the friction and lag evidence (`signals.convention`) over the steady phase, and what was declared
    (`declared` other than 'auto' wins over the metadata's `sensor.force_convention`)."""
    config = config or ConventionConfig()
    friction = friction_evidence(along_u, normal_u, steady.mask, config)
    steady_grid = resample(s_u, steady.mask.astype(np.float64), grid) >= 0.5
    short, long = sorted(band_mm)
    along_g, normal_g = _on_grid(s_u, along_u, grid), _on_grid(s_u, normal_u, grid)
    lag: Evidence
    if grid.n >= 10 and np.all(np.isfinite(along_g)) and np.all(np.isfinite(normal_g)):
        rate = 1.0 / grid.step_mm
        band = [band_filter(v - np.mean(v), 1.0 / long, 1.0 / short, rate) for v in (along_g, normal_g)]
        lag = lag_evidence(band[0], band[1], steady_grid, config, step_mm=grid.step_mm)
    else:
        lag = lag_evidence(np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool), config)
    if declared != "auto":
        return decide((friction, lag), declared, "option")
    from_metadata = declared_in_metadata(metadata or {})
    return decide((friction, lag), from_metadata, "metadata" if from_metadata else None)


@dataclass(frozen=True, eq=False)
class AlongTravel:
    """The projected along-travel force on a uniform time base, with what the signal needs besides."""

    t_w: Int64Array
    t_u: Int64Array
    x_u: FloatArray
    normal_u: FloatArray
    s_u: FloatArray
    bridged_u: BoolArray
    masked_u: BoolArray
    rate: float
    steady: SteadyContact
    description: str
    sensor_yaw_deg: float | None


def along_travel(
    session: Session,
    pose: PoseTrack,
    wrench: WrenchTrack,
    axis: SpineAxis,
    config: ForceFilterConfig,
    sensor_yaw_deg: float | None,
) -> AlongTravel:
    """The along-travel force [N] of `session` (`tangential_component`; `sensor_yaw_deg` None: as the metadata
    declares it) and the normal force on a uniform time base, positions along `axis` and the steady phase."""
    if sensor_yaw_deg is None:
        sensor_yaw_deg = metadata_sensor_yaw_deg(session.metadata)
    t_w, tangential, description = tangential_component(
        session, axis, pose, sensor_yaw_deg=sensor_yaw_deg, band_mm=config.selection_band_mm
    )
    force = np.asarray(wrench.force_n, dtype=np.float64)
    normal_w = np.sqrt(np.maximum(np.sum(force * force, axis=1) - tangential * tangential, 0.0))
    t_u, x_u, bridged_u, masked_u, rate = _uniform(t_w, tangential, config.max_bridge_s)
    _, normal_u, _, _, _ = _uniform(t_w, np.where(np.isfinite(tangential), normal_w, np.nan), np.inf)
    s_u = position_along_mm(axis, pose, t_u)
    steady = steady_contact(t_u, s_u, normal_u, config.steady)
    return AlongTravel(
        t_w, t_u, x_u, normal_u, s_u, bridged_u, masked_u, rate, steady, description, sensor_yaw_deg
    )


def session_force_convention(
    session: Session,
    config: ForceFilterConfig | None = None,
    *,
    convention: ConventionChoice = "auto",
    sensor_yaw_deg: float | None = None,
    convention_config: ConventionConfig | None = None,
) -> ConventionDecision:
    """The force convention of `session` as `force_signal` decides it (on a 1 mm grid along the fitted
    spine axis), without making the signal: what `spinefuse inspect` shows."""
    config = config or ForceFilterConfig.preset("paper")
    pose, wrench = session.pose, session.wrench
    if pose is None or wrench is None:
        missing = "probe pose" if pose is None else "wrench stream"
        raise SignalError(f"{session.source}: no {missing}; the force convention needs pose and force")
    axis = fit_spine_axis(pose)
    grid = make_grid(position_along_mm(axis, pose, pose.t_ns))
    along = along_travel(session, pose, wrench, axis, config, sensor_yaw_deg)
    return force_convention(
        along.t_u,
        along.x_u,
        along.normal_u,
        along.s_u,
        along.steady,
        grid,
        config.selection_band_mm,
        declared=convention,
        metadata=session.metadata,
        config=convention_config,
    )

"""The spine axis and the spatial grid: from probe poses to positions along the scan [mm].

The scan direction is the principal axis of the probe positions (data_schema: "scan direction"), oriented
from the first towards the last position. A position along the scan is the projection of the probe
position onto that axis, measured from the first pose sample: s = (p − p₀) · û [mm]. This is the label
coordinate ("scan arc length from the first pose sample"): for a straight scan it equals the arc length.
Projection is preferred over the cumulative path length because pose jitter, lateral corrections and small
reversals all add to the path length (0.03 mm of jitter at 100 Hz adds ~4 mm per second of standstill)
while they do not move the probe along the spine.

Signals sampled at irregular positions (the probe accelerates, pauses, may reverse a little) are put on an
equally spaced `SpatialGrid` with `resample`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..config import Config
from ..errors import ConfigError, InputError, SignalError
from ..io.session import PoseTrack

MIN_TRAVEL_MM = 5.0
"""Below this extent along the axis [mm] the probe is taken as not moving: no axis can be fitted."""
DEDUP_MM = 0.5
"""Positions closer than this to the last kept one [mm] are dropped before the fit, so pauses do not weigh."""
MAX_EXTRAPOLATION_S = 0.5
"""`position_along_mm` holds the first/last pose this long [s] outside the pose span, then gives NaN."""


@dataclass(frozen=True, eq=False)
class SpineAxis(Config):
    """The scan direction in the robot base frame.

    `origin_m` is the first finite pose sample [m] (the zero of positions along the scan), `direction` a
    unit vector oriented from the first towards the last probe position, `lateral_rms_mm` the RMS distance
    [mm] of the (de-duplicated) positions from the fitted line, `span_mm` their extent along it [mm].
    """

    origin_m: FloatArray
    direction: FloatArray
    method: str
    lateral_rms_mm: float
    span_mm: float = 0.0


def _finite_positions(pose: PoseTrack | None) -> tuple[Int64Array, FloatArray]:
    if pose is None or len(pose) == 0:
        raise SignalError("no probe pose: the spine axis needs the probe positions")
    ok = np.all(np.isfinite(pose.position_m), axis=1)
    if int(ok.sum()) < 2:
        raise SignalError(f"the pose has {int(ok.sum())} finite position(s); the spine axis needs at least 2")
    return pose.t_ns[ok], np.asarray(pose.position_m[ok], dtype=np.float64)


def _deduplicate(points: FloatArray, min_step: float) -> FloatArray:
    """Keep a point only when it lies at least `min_step` from the last kept one (same unit as points).
    The walk is sequential (each test depends on the last kept point), so it runs over Python floats:
    numpy's per-element overhead made it the costliest step of an online update."""
    rows = points.tolist()  # N × 3 positions
    kept = [0]
    lx, ly, lz = rows[0]
    for i in range(1, len(rows)):
        x, y, z = rows[i]
        if math.sqrt((x - lx) * (x - lx) + (y - ly) * (y - ly) + (z - lz) * (z - lz)) >= min_step:
            kept.append(i)
            lx, ly, lz = x, y, z
    return points[kept]


def fit_spine_axis(pose: PoseTrack | None) -> SpineAxis:
    """The principal axis of the probe positions (SVD of the centred positions).

    Positions are de-duplicated first (a point is kept when it is at least 0.5 mm from the last kept one),
    so that pauses, where hundreds of samples sit at one spot, carry no more weight than any other 0.5 mm of
    the path; jitter, lateral corrections and small reversals average out in the fit. Works along any base
    direction, including a z slope. Raises `SignalError` when the pose is missing or the probe moves less
    than 5 mm along its principal axis.
    """
    _, p = _finite_positions(pose)
    q = _deduplicate(p, DEDUP_MM * 1e-3)
    if len(q) < 2:
        raise SignalError(
            f"the probe does not move: all positions lie within {DEDUP_MM} mm of the first "
            f"(at least {MIN_TRAVEL_MM:g} mm of travel along the spine is needed)"
        )
    centroid = q.mean(axis=0)
    _, _, vt = np.linalg.svd(q - centroid, full_matrices=False)
    direction = np.asarray(vt[0], dtype=np.float64)
    if float(np.dot(p[-1] - p[0], direction)) < 0:
        direction = -direction
    along = (q - centroid) @ direction
    span_mm = float(np.ptp(along)) * 1e3
    if span_mm < MIN_TRAVEL_MM:
        raise SignalError(
            f"the probe does not move: it spans {span_mm:.2f} mm along its principal axis "
            f"(at least {MIN_TRAVEL_MM:g} mm is needed)"
        )
    lateral = (q - centroid) - np.outer(along, direction)
    lateral_rms_mm = float(np.sqrt(np.mean(np.sum(lateral**2, axis=1)))) * 1e3
    method = f"svd of {len(q)} of {len(p)} finite positions, de-duplicated at {DEDUP_MM:g} mm"
    return SpineAxis(p[0].copy(), direction, method, lateral_rms_mm, span_mm)


def position_along_mm(axis: SpineAxis, pose: PoseTrack, t_ns: npt.ArrayLike) -> FloatArray:
    """Position along the scan [mm] at times `t_ns` [ns]: (p(t) − p₀) · û, p linearly interpolated.

    p₀ is `axis.origin_m` (the first pose sample), so this is the label coordinate; for a straight scan it
    equals the arc length, without the inflation that jitter and lateral corrections give a cumulative path
    length. Times up to 0.5 s outside the pose's span get the first/last position; further out, NaN.
    """
    t_pose, p = _finite_positions(pose)
    s_pose = (p - axis.origin_m) @ axis.direction * 1e3
    t = np.asarray(t_ns, dtype=np.int64)
    ref = t_pose[0]
    x = (t - ref).astype(np.float64) * 1e-9
    xp = (t_pose - ref).astype(np.float64) * 1e-9
    out = np.asarray(np.interp(x, xp, s_pose), dtype=np.float64)
    outside = (x < xp[0] - MAX_EXTRAPOLATION_S) | (x > xp[-1] + MAX_EXTRAPOLATION_S)
    out[outside] = np.nan
    return out


def cruise_speed_mm_s(t_ns: Int64Array, s_mm: FloatArray) -> float:
    """Mean speed [mm/s] over the middle 90 % of the scanned range (to quote cut-offs in both units)."""
    lo, hi = float(np.min(s_mm)), float(np.max(s_mm))
    a = int(np.argmax(s_mm > lo + 0.05 * (hi - lo)))
    b = len(s_mm) - 1 - int(np.argmax(s_mm[::-1] < lo + 0.95 * (hi - lo)))
    duration = (int(t_ns[b]) - int(t_ns[a])) * 1e-9
    return float((s_mm[b] - s_mm[a]) / duration) if duration > 0 else float("nan")


@dataclass(frozen=True)
class SpatialGrid(Config):
    """Equally spaced positions along the scan: `start_mm` + i · `step_mm`, i = 0 … n − 1 [mm].

    Sample i stands for the cell [position − step/2, position + step/2).
    """

    start_mm: float
    step_mm: float
    n: int

    @property
    def positions_mm(self) -> FloatArray:
        return self.start_mm + self.step_mm * np.arange(self.n, dtype=np.float64)

    @property
    def end_mm(self) -> float:
        """The last grid position [mm]."""
        return self.start_mm + self.step_mm * (self.n - 1)


def make_grid(s_mm: npt.ArrayLike, step_mm: float = 1.0) -> SpatialGrid:
    """A grid over the scanned range of positions `s_mm` [mm]: every multiple of `step_mm` inside it.

    Aligning the positions to multiples of the step makes grids of different sessions line up.
    """
    if not np.isfinite(step_mm) or step_mm <= 0:
        raise ConfigError(f"grid step must be a positive number of mm, got {step_mm!r}")
    s = np.asarray(s_mm, dtype=np.float64)
    s = s[np.isfinite(s)]
    if s.size == 0:
        raise SignalError("no finite positions to build a grid on")
    start = float(np.ceil(s.min() / step_mm - 1e-9)) * step_mm + 0.0  # no -0.0
    stop = float(np.floor(s.max() / step_mm + 1e-9)) * step_mm
    n = round((stop - start) / step_mm) + 1
    if n < 2:
        raise SignalError(
            f"the scanned range {s.min():.2f}…{s.max():.2f} mm holds fewer than two {step_mm:g} mm grid steps"
        )
    return SpatialGrid(start, float(step_mm), int(n))


def cell_index(s_mm: FloatArray, grid: SpatialGrid) -> Int64Array:
    """Index of the grid cell each position falls in; −1 outside the grid (or for NaN)."""
    with np.errstate(invalid="ignore"):
        idx = np.floor((s_mm - grid.start_mm) / grid.step_mm + 0.5)
    ok = np.isfinite(idx) & (idx >= 0) & (idx < grid.n)
    return np.where(ok, np.nan_to_num(idx, nan=-1.0), -1.0).astype(np.int64)


def resample(s_mm: npt.ArrayLike, values: npt.ArrayLike, grid: SpatialGrid) -> FloatArray:
    """Values sampled at positions `s_mm` [mm] (any order: pauses and reversals are fine) on `grid`.

    The finite samples in each cell are averaged, both their positions and their values; the grid values
    are then the linear interpolation through these cell means, which fills cells without samples and is
    exact for signals linear in s (a cell's mean position need not be its centre). Grid positions within one
    step beyond the outermost cell means are extrapolated linearly; further out they are NaN.
    """
    s = np.asarray(s_mm, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if s.shape != v.shape:
        raise InputError(f"positions {s.shape} and values {v.shape} differ in shape")
    ok = np.isfinite(s) & np.isfinite(v)
    idx = cell_index(np.where(ok, s, np.nan), grid)
    use = idx >= 0
    if not np.any(use):
        raise SignalError("no finite samples fall on the grid")
    idx, s, v = idx[use], s[use], v[use]
    count = np.bincount(idx, minlength=grid.n)
    filled = count > 0
    mean_s = np.bincount(idx, weights=s, minlength=grid.n)[filled] / count[filled]
    mean_v = np.bincount(idx, weights=v, minlength=grid.n)[filled] / count[filled]
    x = grid.positions_mm
    if len(mean_s) == 1:
        out = np.full(grid.n, mean_v[0])
    else:
        out = np.asarray(np.interp(x, mean_s, mean_v), dtype=np.float64)
        lo, hi = x < mean_s[0], x > mean_s[-1]
        slope_lo = (mean_v[1] - mean_v[0]) / (mean_s[1] - mean_s[0])
        slope_hi = (mean_v[-1] - mean_v[-2]) / (mean_s[-1] - mean_s[-2])
        out[lo] = mean_v[0] + (x[lo] - mean_s[0]) * slope_lo
        out[hi] = mean_v[-1] + (x[hi] - mean_s[-1]) * slope_hi
    far = (x < mean_s[0] - grid.step_mm) | (x > mean_s[-1] + grid.step_mm)
    out[far] = np.nan
    return out

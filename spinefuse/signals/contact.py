"""Steady contact: the part of a scan where the probe slides at its cruise speed under its set contact force.

Approach, placing, start-up, stop and lift-off are transients: the probe stands still or accelerates, the
contact force is building up or falling away, static friction lets go. Robust signal statistics (the force
convention's evidence, the force signal's normalisation scale) are taken over the steady phase only.

A sample is steady when the probe's speed along the scan, smoothed over `speed_window_s`, lies within
`speed_band` × the cruise speed (the median smoothed speed of the moving samples) and the normal contact
force lies within `normal_band` × its median over the moving samples. The steady phase is the span from the
first to the last such sample, shortened by `settle_s` at both ends (friction and the force controller
settle after the start and before the stop); isolated slow samples inside it (a hesitation, duplicated
pose samples) do not cut it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..arrays import BoolArray, FloatArray, Int64Array
from ..config import Config
from ..errors import ConfigError


@dataclass(frozen=True)
class SteadyContactConfig(Config):
    """How the steady-contact phase of a scan is found (see the module docstring)."""

    speed_window_s: float = 1.0
    """Moving-average window [s] of the speed along the scan."""
    speed_band: tuple[float, float] = (0.5, 1.5)
    """Smoothed speed within this band × the cruise speed counts as cruising (unitless factors)."""
    normal_band: tuple[float, float] = (0.5, 1.5)
    """Normal force within this band × its median while moving counts as in contact (unitless factors)."""
    settle_s: float = 1.0
    """Time [s] dropped at each end of the steady span."""
    min_fraction: float = 0.2
    """With less of the recording steady than this, no steady phase is reported (statistics use all)."""

    def __post_init__(self) -> None:
        for name in ("speed_band", "normal_band"):
            lo, hi = getattr(self, name)
            if not 0 <= lo < hi:
                raise ConfigError(f"steady contact {name} must be 0 <= low < high, got {(lo, hi)!r}")
        if not self.speed_window_s > 0 or self.settle_s < 0 or not 0 <= self.min_fraction < 1:
            raise ConfigError(
                "steady contact needs speed_window_s > 0, settle_s >= 0 and 0 <= min_fraction < 1, got "
                f"{self.speed_window_s!r}, {self.settle_s!r}, {self.min_fraction!r}"
            )


@dataclass(frozen=True)
class SteadyContact:
    """The steady phase on a time base: `mask` per sample, its span [ns], the figures that defined it."""

    mask: BoolArray
    start_ns: int | None
    stop_ns: int | None
    cruise_speed_mm_s: float
    median_normal_n: float
    fraction: float
    """Fraction of the samples inside the steady phase."""
    found: bool
    """False when too little of the scan was steady: `mask` is then all True (statistics use everything)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "found": self.found,
            "start_ns": self.start_ns,
            "stop_ns": self.stop_ns,
            "fraction": self.fraction,
            "cruise_speed_mm_s": self.cruise_speed_mm_s,
            "median_normal_n": self.median_normal_n,
        }


def smoothed_speed_mm_s(t_ns: Int64Array, s_mm: FloatArray, window_s: float) -> FloatArray:
    """Speed along the scan [mm/s] at each sample: the displacement over a centred window of `window_s`
    (clipped at the ends) divided by its duration, which averages repeated and jittered samples."""
    t = (np.asarray(t_ns, dtype=np.int64) - int(t_ns[0])).astype(np.float64) * 1e-9
    s = np.asarray(s_mm, dtype=np.float64)
    if len(t) < 2:
        return np.zeros(len(t))
    half = window_s / 2.0
    lo = np.clip(t - half, t[0], t[-1])
    hi = np.clip(t + half, t[0], t[-1])
    ds = np.interp(hi, t, s) - np.interp(lo, t, s)
    dt = hi - lo
    return np.where(dt > 0, ds / np.maximum(dt, 1e-12), 0.0)


def steady_contact(
    t_ns: Int64Array,
    s_mm: FloatArray,
    normal_n: FloatArray,
    config: SteadyContactConfig | None = None,
) -> SteadyContact:
    """The steady-contact phase of samples at times `t_ns` [ns] (increasing), positions along the scan
    `s_mm` [mm] and normal contact force magnitudes `normal_n` [N]."""
    config = config or SteadyContactConfig()
    t = np.asarray(t_ns, dtype=np.int64)
    n = len(t)
    everything = np.ones(n, dtype=bool)
    speed = smoothed_speed_mm_s(t, s_mm, config.speed_window_s)
    normal = np.asarray(normal_n, dtype=np.float64)
    finite = np.isfinite(speed) & np.isfinite(normal)
    moving = finite & (speed > 0.1 * max(float(np.nanmax(np.where(finite, speed, 0.0))), 1e-9))
    if n < 3 or int(moving.sum()) < 3:
        return SteadyContact(everything, None, None, float("nan"), float("nan"), 1.0, False)
    cruise = float(np.median(speed[moving]))
    median_normal = float(np.median(normal[moving]))
    if not median_normal > 0:  # no contact force while moving
        return SteadyContact(everything, None, None, cruise, median_normal, 1.0, False)
    ok = finite & (speed >= config.speed_band[0] * cruise) & (speed <= config.speed_band[1] * cruise)
    low, high = (factor * median_normal for factor in config.normal_band)
    ok &= (normal >= low) & (normal <= high)
    if not np.any(ok):
        return SteadyContact(everything, None, None, cruise, median_normal, 1.0, False)
    settle_ns = round(config.settle_s * 1e9)
    start = int(t[np.argmax(ok)]) + settle_ns
    stop = int(t[n - 1 - int(np.argmax(ok[::-1]))]) - settle_ns
    mask = (t >= start) & (t <= stop)
    fraction = float(np.mean(mask))
    if stop <= start or fraction < config.min_fraction:
        return SteadyContact(everything, None, None, cruise, median_normal, 1.0, False)
    return SteadyContact(mask, start, stop, cruise, median_normal, fraction, True)

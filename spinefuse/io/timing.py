"""Timing of one stream: sorting, duplicate removal, rate and gaps. Shared by every reader."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ..arrays import Int64Array
from .session import Gap

GAP_FACTOR = 1.5
"""An interval longer than this many typical sample periods is reported as a gap (one dropped frame at a
steady rate doubles the interval, so it is caught)."""


class Ordering(NamedTuple):
    """Indices that put a stream in strictly increasing time order, and what was dropped.

    `duplicates`: samples that repeat the previous sample's time and value; `conflicts`: samples that repeat
    its time with another value (the first is kept, so that every track is strictly increasing).
    """

    keep: npt.NDArray[np.intp]
    duplicates: int
    out_of_order: int
    conflicts: int = 0


def order_samples(t_ns: Int64Array, payload_key: Int64Array | None = None) -> Ordering:
    """Stable time order, keeping the first sample of each time stamp.

    `payload_key` (a fingerprint per sample) tells exact duplicates from conflicting samples; without it
    every repeated time counts as a duplicate. `out_of_order` counts samples that arrived earlier in time
    than their predecessor in the file.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    out_of_order = int(np.count_nonzero(np.diff(t) < 0)) if len(t) > 1 else 0
    order = np.argsort(t, kind="stable")
    ts = t[order]
    repeat = np.zeros(len(ts), dtype=bool)
    exact = np.zeros(len(ts), dtype=bool)
    if len(ts) > 1:
        repeat[1:] = ts[1:] == ts[:-1]
        if payload_key is None:
            exact = repeat
        else:
            keys = np.asarray(payload_key)[order]
            # compare with the first sample of the run of equal times, which is the one kept
            run_start = np.maximum.accumulate(np.where(repeat, 0, np.arange(len(ts))))
            exact = repeat & (keys == keys[run_start])
    return Ordering(order[~repeat], int(exact.sum()), out_of_order, int((repeat & ~exact).sum()))


def typical_period_ns(t_ns: Int64Array) -> float | None:
    """Mean sample interval [ns] without the longest 1 % of intervals (so rare gaps do not inflate it and
    bursty receive times do not shrink it, as a median would)."""
    if len(t_ns) < 2:
        return None
    dt = np.diff(np.sort(np.asarray(t_ns, dtype=np.int64))).astype(np.float64)
    if not np.any(dt > 0):
        return None
    kept = dt[dt <= np.percentile(dt, 99)] if len(dt) >= 100 else dt
    period = float(kept.mean())
    return period if period > 0 else None


def rate_hz(t_ns: Int64Array) -> float | None:
    """Typical sample rate [Hz], or None with fewer than two distinct times."""
    period = typical_period_ns(t_ns)
    return None if period is None else 1e9 / period


def find_gaps(t_ns: Int64Array, factor: float = GAP_FACTOR) -> tuple[Gap, ...]:
    """Intervals longer than `factor` × the typical period (frame drops, sensor dropouts).

    For streams whose intervals jitter, the limit is raised to the period plus six robust standard
    deviations of the intervals, so timing noise is not reported as gaps.
    """
    period = typical_period_ns(t_ns)
    if period is None or len(t_ns) < 3:
        return ()
    t = np.sort(np.asarray(t_ns, dtype=np.int64))
    dt = np.diff(t)
    spread = 1.4826 * float(np.median(np.abs(dt - np.median(dt))))
    idx = np.flatnonzero(dt > max(factor * period, period + 6.0 * spread))
    return tuple(Gap(int(t[i]), int(dt[i])) for i in idx)

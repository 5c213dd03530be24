"""The robust steps of the force signal: spikes removed, transients held, percentile normalisation.

With `ForceFilterConfig.robust`, `signals.force` removes single spikes (a Hampel filter on a running median),
holds the samples outside the steady-contact phase at the phase's end values before filtering, and scales
the filtered force by its percentiles over the steady phase, clipped to [0, 1].
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..arrays import BoolArray, FloatArray, Int64Array
from .contact import SteadyContact


def running_median(x: FloatArray, window: int) -> FloatArray:
    """Median over `window` (odd) samples centred on each sample, the ends extended by their edge value:
    `scipy.ndimage.median_filter(x, size=window, mode='nearest')` (the same numbers: a median of an odd
    count is one of the samples), in numpy, in chunks of 4096 samples."""
    half = window // 2
    padded = np.pad(np.asarray(x, dtype=np.float64), half, mode="edge")
    views = np.lib.stride_tricks.sliding_window_view(padded, window)
    out = np.empty(len(x))
    for start in range(0, len(x), 4096):
        block = np.array(views[start : start + 4096])  # np.median's own copy and checks cost 4× this
        block.partition(half, axis=1)
        out[start : start + 4096] = block[:, half]
    return out


def despike(x: FloatArray, window: int, sigma: float) -> tuple[FloatArray, int]:
    """Hampel filter: samples further than `sigma` robust standard deviations (1.4826 × the median
    absolute deviation of the whole signal from its running median over `window` samples) from that
    running median are replaced by it. Returns the cleaned signal and how many samples were replaced."""
    window = max(5, window | 1)
    if len(x) < window:
        return x.copy(), 0
    med = running_median(x, window)
    resid = x - med
    scale = 1.4826 * float(np.median(np.abs(resid - np.median(resid))))
    if scale <= 0:
        return x.copy(), 0
    spikes = np.abs(resid) > sigma * scale
    return np.where(spikes, med, x), int(spikes.sum())


def hold_transients(x: FloatArray, t_ns: Int64Array, steady: SteadyContact, settle_s: float) -> FloatArray:
    """`x` with the samples before and after the steady phase replaced by the median of the first and
    last `settle_s` (at least 0.25 s) of the phase, so start and stop transients reach no filter."""
    if not steady.found or steady.start_ns is None or steady.stop_ns is None:
        return x.copy()
    out = x.copy()
    span_ns = round(max(settle_s, 0.25) * 1e9)
    head = steady.mask & (t_ns <= steady.start_ns + span_ns)
    tail = steady.mask & (t_ns >= steady.stop_ns - span_ns)
    out[t_ns < steady.start_ns] = float(np.median(x[head]))
    out[t_ns > steady.stop_ns] = float(np.median(x[tail]))
    return out


def robust_normalise(
    x: FloatArray, valid: BoolArray, steady: BoolArray, percentiles: tuple[float, float]
) -> tuple[FloatArray, dict[str, Any], str | None]:
    """`x` scaled so that its `percentiles` [%] over the valid steady cells (all valid cells when none is
    steady) map to 0 and 1, clipped to [0, 1]; with a record of the scale [N] and the clipped fraction."""
    out = np.full(len(x), np.nan)
    basis = valid & steady if np.any(valid & steady) else valid
    lo, hi = (float(v) for v in np.percentile(x[basis], percentiles))
    record: dict[str, Any] = {"low_n": lo, "high_n": hi, "cells": int(basis.sum())}
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        out[valid] = 0.0
        record["clipped_fraction"] = 0.0
        return out, record, "the filtered force is constant over the steady phase; normalised to 0"
    scaled = (x[valid] - lo) / (hi - lo)
    record["clipped_fraction"] = float(np.mean((scaled < 0.0) | (scaled > 1.0)))
    out[valid] = np.clip(scaled, 0.0, 1.0)
    return out, record, None

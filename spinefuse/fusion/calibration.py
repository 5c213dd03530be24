"""Calibrated confidence: temperature scaling and the expected calibration error (Guo et al., ICML 2017,
"On Calibration of Modern Neural Networks").

Temperature scaling divides a network's logits by one scalar T > 0 before the softmax; T is fitted by
minimising the negative log-likelihood of the true classes on held-out data (it leaves the argmax, and so
the raw classes, unchanged). T > 1 softens over-confident probabilities.

Expected calibration error (ECE): the confidences are put in `n_bins` equal-width bins over [0, 1]
(bin b holds (b/n, (b+1)/n], the first one also 0); ECE = Σ_b (n_b / N) · |accuracy_b − mean confidence_b|,
with accuracy_b the fraction of that bin's predictions that were correct. 0 is perfectly calibrated.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..config import record_dict
from ..errors import InputError

N_BINS = 15
"""Bins of the ECE and the reliability diagram (Guo et al. use 15)."""
TEMPERATURE_BOUNDS: tuple[float, float] = (0.05, 20.0)
"""Range searched for the temperature."""


def softmax(logits: npt.ArrayLike, temperature: float = 1.0) -> FloatArray:
    """Softmax over the first axis (classes) of `logits` (C×N) divided by `temperature`."""
    z = np.asarray(logits, dtype=np.float64) / float(temperature)
    z = z - z.max(axis=0, keepdims=True)
    e = np.exp(z)
    out: FloatArray = e / e.sum(axis=0, keepdims=True)
    return out


def _nll(logits: FloatArray, targets: Int64Array, temperature: float) -> float:
    z = logits / temperature
    top = z.max(axis=0)
    log_norm = top + np.log(np.exp(z - top).sum(axis=0))
    return float(np.mean(log_norm - z[targets, np.arange(targets.size)]))


def fit_temperature(logits: npt.ArrayLike, targets: npt.ArrayLike) -> float:
    """The temperature T minimising the mean negative log-likelihood of `targets` (N classes) under
    softmax(`logits` (C×N) / T); searched over `TEMPERATURE_BOUNDS` in log T. Targets < 0 are ignored;
    with no target left, T = 1."""
    from scipy.optimize import minimize_scalar

    z = np.asarray(logits, dtype=np.float64)
    y = np.asarray(targets, dtype=np.int64)
    if z.ndim != 2 or y.shape != (z.shape[1],):
        raise InputError(f"logits must be C×N with one target per column; got {z.shape} and {y.shape}")
    keep = (y >= 0) & (y < z.shape[0]) & np.all(np.isfinite(z), axis=0)
    if not np.any(keep):
        return 1.0
    z, y = z[:, keep], y[keep]
    lo, hi = np.log(TEMPERATURE_BOUNDS[0]), np.log(TEMPERATURE_BOUNDS[1])
    res = minimize_scalar(
        lambda log_t: _nll(z, y, float(np.exp(log_t))),
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-4},
    )
    return float(np.exp(res.x))


class ReliabilityBins(NamedTuple):
    """Per equal-width confidence bin: edges (n + 1), mean confidence, accuracy (NaN when empty), count."""

    edges: FloatArray
    confidence: FloatArray
    accuracy: FloatArray
    counts: Int64Array

    @property
    def ece(self) -> float:
        """Expected calibration error of these bins (0 when they hold nothing)."""
        total = int(self.counts.sum())
        if total == 0:
            return 0.0
        full = self.counts > 0
        gaps = np.abs(self.accuracy[full] - self.confidence[full])
        return float(np.sum(self.counts[full] * gaps) / total)

    def to_dict(self) -> dict[str, Any]:
        """Every field (`record_dict`: arrays as lists) and the `ece`."""
        return record_dict(self) | {"ece": self.ece}


def reliability_bins(
    confidence: npt.ArrayLike, correct: npt.ArrayLike, n_bins: int = N_BINS
) -> ReliabilityBins:
    """Bin predictions by confidence [0, 1] (see the module docstring) with whether each was correct."""
    c = np.asarray(confidence, dtype=np.float64).ravel()
    ok = np.asarray(correct, dtype=bool).ravel()
    if c.shape != ok.shape:
        raise InputError(f"{c.size} confidences for {ok.size} outcomes")
    if n_bins < 1:
        raise InputError(f"n_bins must be at least 1, got {n_bins}")
    if np.any(~np.isfinite(c)) or np.any((c < 0) | (c > 1)):
        raise InputError("confidences must lie in [0, 1]")
    idx = np.clip(np.ceil(c * n_bins).astype(np.int64) - 1, 0, n_bins - 1)
    count = np.bincount(idx, minlength=n_bins).astype(np.int64)
    sum_c = np.bincount(idx, weights=c, minlength=n_bins)
    sum_ok = np.bincount(idx, weights=ok.astype(np.float64), minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_c = np.where(count > 0, sum_c / count, np.nan)
        acc = np.where(count > 0, sum_ok / count, np.nan)
    return ReliabilityBins(np.linspace(0.0, 1.0, n_bins + 1), mean_c, acc, count)


def expected_calibration_error(
    confidence: npt.ArrayLike, correct: npt.ArrayLike, n_bins: int = N_BINS
) -> float:
    """ECE of predictions with these confidences [0, 1] and outcomes (see the module docstring)."""
    return reliability_bins(confidence, correct, n_bins).ece

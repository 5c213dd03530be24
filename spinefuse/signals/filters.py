"""The filters of both signals (force and ultrasound): Butterworth low-pass, drift removal, their check.

Filter semantics, in one place:

* A cut-off is where the single pass of the Butterworth design has gain 1/√2 (−3 dB). Applied zero-phase
  (`sosfiltfilt`, forward and backward) the gain there is 0.5 (−6 dB) and nothing is shifted; applied
  causally (`sosfilt`, what an online system can do) it stays 1/√2 but the output lags (a 0.3 Hz 2nd-order
  low-pass delays by ~0.75 s, i.e. 15 mm at 20 mm/s). The signal configs' `zero_phase` records which ran.
* `domain='time'`: cut-offs in Hz, applied on a uniform time base, then resampled on the grid.
  `domain='space'`: cut-offs in cycles/mm, applied on the grid after resampling.
* `normalised=True`: cut-offs are fractions of the Nyquist frequency of the samples they were designed for
  (`scipy.signal.butter`'s `Wn`).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError, InputError

FloatArray = npt.NDArray[np.float64]
FilterDomain = Literal["time", "space"]


def cutoff_unit(domain: str, normalised: bool) -> str:
    """The unit of a filter's cut-offs: Hz (time), cycles/mm (space) or a fraction of the Nyquist."""
    if normalised:
        return "fraction of Nyquist"
    return "Hz" if domain == "time" else "cycles/mm"


def check_filter_settings(kind: str, domain: str, normalised: bool, order: int, **cutoffs: float) -> None:
    """Refuse a filter configuration (of the `kind` signal) that cannot run, naming the bad field."""
    if domain not in ("time", "space"):
        raise ConfigError(f"{kind} filter domain must be 'time' or 'space', got {domain!r}")
    for label, value in cutoffs.items():
        if not np.isfinite(value) or value <= 0 or (normalised and value >= 1):
            bound = "in (0, 1)" if normalised else "positive"
            raise ConfigError(f"{kind} filter {label} must be {bound}, got {value!r}")
    if order < 1:
        raise ConfigError(f"{kind} filter order must be at least 1, got {order}")


def _sos(cutoff: float, rate: float, order: int) -> FloatArray:
    wn = cutoff / (rate / 2.0)
    if not 0.0 < wn < 1.0:
        raise ConfigError(
            f"cut-off {cutoff:g} lies outside (0, Nyquist = {rate / 2:g}) for samples at rate {rate:g}"
        )
    from scipy.signal import butter  # scipy.signal takes ~0.6 s to import: only when a filter runs

    return np.asarray(butter(order, wn, output="sos"), dtype=np.float64)


def lowpass(
    x: npt.ArrayLike, cutoff: float, rate: float, *, order: int = 2, zero_phase: bool = True
) -> FloatArray:
    """Butterworth low-pass of evenly spaced samples; `cutoff` and `rate` in one unit (Hz and Hz, or
    cycles/mm and samples/mm).

    Zero-phase (`sosfiltfilt` of the residual of a least-squares line, extended evenly by one cut-off period
    or the whole signal, line added back): gain 0.5 at the cut-off. Causal (`sosfilt`, started in steady
    state at the first value): gain 1/√2 at the cut-off.
    """
    data = np.asarray(x, dtype=np.float64)
    if data.ndim != 1:
        raise InputError("lowpass expects a 1D signal")
    if len(data) < 3:
        return data.copy()
    from scipy.signal import sosfilt, sosfilt_zi, sosfiltfilt

    sos = _sos(cutoff, rate, order)
    if zero_phase:
        # A zero-phase low-pass passes a straight line unchanged, so filter the residual of the
        # least-squares line and add the line back: ramps stay exact to the ends, and the even extension
        # of the residual does not hinge on one (noisy) end sample as an odd extension would.
        index = np.arange(len(data), dtype=np.float64)
        line = np.polyval(np.polyfit(index, data, 1), index)
        padlen = min(len(data) - 1, int(np.ceil(rate / cutoff)))
        smooth = sosfiltfilt(sos, data - line, padtype="even", padlen=padlen)
        return np.asarray(smooth + line, dtype=np.float64)
    zi = sosfilt_zi(sos) * data[0]
    out, _ = sosfilt(sos, data, zi=zi)
    return np.asarray(out, dtype=np.float64)


def remove_drift(
    x: npt.ArrayLike, cutoff: float, rate: float, *, order: int = 2, zero_phase: bool = True
) -> FloatArray:
    """`x` minus its Butterworth low-pass at `cutoff` (units as in `lowpass`)."""
    data = np.asarray(x, dtype=np.float64)
    return data - lowpass(data, cutoff, rate, order=order, zero_phase=zero_phase)


def band_filter(
    x: npt.ArrayLike,
    drift_cutoff: float,
    lowpass_cutoff: float,
    rate: float,
    *,
    order: int = 2,
    zero_phase: bool = True,
) -> FloatArray:
    """The force pipeline's two stages: drift removal at `drift_cutoff`, then low-pass at `lowpass_cutoff`."""
    undrifted = remove_drift(x, drift_cutoff, rate, order=order, zero_phase=zero_phase)
    return lowpass(undrifted, lowpass_cutoff, rate, order=order, zero_phase=zero_phase)

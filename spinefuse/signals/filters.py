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

The passes are scipy's (`sosfilt` started in steady state, `sosfiltfilt` with even padding) computed in
numpy (`_sosfilt`: equal to scipy's within ~1e-10 of the signal's range, its own rounding for poles this
close to 1), and the designs of orders 1 and 2 are made here, cached per (cut-off, rate, order): a short
`analyze` no longer imports scipy.signal for them (~0.6 s of a 2-core machine, most of its force signal).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..errors import ConfigError, InputError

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


@lru_cache(maxsize=64)
def _sos(cutoff: float, rate: float, order: int) -> FloatArray:
    """Second-order sections of the Butterworth low-pass, one design per (cut-off, rate, order) per process.

    Orders 1 and 2 (every preset's) are designed here in closed form, as `scipy.signal.butter` designs them
    (analog prototype, pre-warped bilinear transform; equal to it within 1e-13 relative), so that no
    filter imports scipy.signal (~0.6 s); higher orders ask scipy."""
    wn = cutoff / (rate / 2.0)
    if not 0.0 < wn < 1.0:
        raise ConfigError(
            f"cut-off {cutoff:g} lies outside (0, Nyquist = {rate / 2:g}) for samples at rate {rate:g}"
        )
    warped = 4.0 * np.tan(np.pi * wn / 2.0)  # butter's fs = 2, pre-warped: 2 fs tan(pi wn / fs)
    if order == 1:
        pole = (4.0 - warped) / (4.0 + warped)
        gain = warped / (4.0 + warped)
        sos = np.array([[gain, gain, 0.0, 1.0, -pole, 0.0]])
    elif order == 2:
        analog = warped * -np.exp(1j * np.pi * np.array([-1.0, 1.0]) / 4.0)
        poles = (4.0 + analog) / (4.0 - analog)
        gain = float(np.real(warped**2 / np.prod(4.0 - analog)))
        p = poles[np.argmax(poles.imag)]
        sos = np.array([[gain, 2.0 * gain, gain, 1.0, -2.0 * p.real, float(np.abs(p) ** 2)]])
    else:
        from scipy.signal import butter  # scipy.signal takes ~0.6 s to import: only for orders above 2

        sos = np.asarray(butter(order, wn, output="sos"), dtype=np.float64)
    sos.setflags(write=False)
    return sos


def _steady_state(sos: FloatArray) -> FloatArray:
    """Initial states (one row of two per section, transposed direct form II) for a unit step input in
    steady state, solved as `scipy.signal.sosfilt_zi` solves them (zi = A·zi + B)."""
    zi = np.empty((len(sos), 2))
    scale = 1.0
    for k, row in enumerate(sos):
        b, a = row[:3] / row[3], row[3:] / row[3]
        i_minus_a = np.array([[1.0 + a[1], -1.0], [a[2], 1.0]])
        zi[k] = scale * np.linalg.solve(i_minus_a, b[1:] - a[1:] * b[0])
        scale *= float(np.sum(b) / np.sum(a))
    return zi


def _recursive(w: FloatArray, a1: float, a2: float) -> FloatArray:
    """y[n] = w[n] − a1·y[n−1] − a2·y[n−2] with y[−1] = y[−2] = 0, in numpy.

    Blocks of L ≈ √n samples: the recursion runs within every block at once (L steps over vectors of
    n/L blocks) from a zero state, then the blocks' true start states are carried block to block (n/L
    scalar steps) and added with the recursion's free responses. O(n) work in 2√n numpy steps."""
    n = len(w)
    size = max(8, int(np.ceil(np.sqrt(n))))
    blocks = -(-n // size)
    flat = np.zeros(blocks * size)
    flat[:n] = w
    x = flat.reshape(blocks, size)
    y = np.empty_like(x)
    prev1 = np.zeros(blocks)
    prev2 = np.zeros(blocks)
    for m in range(size):
        y[:, m] = x[:, m] - a1 * prev1 - a2 * prev2
        prev2, prev1 = prev1, y[:, m]
    # free response to a unit start state: g1 from y[-1] = 1, g2 from y[-2] = 1
    g1, g2 = np.empty(size), np.empty(size)
    p1, p2, q1, q2 = 1.0, 0.0, 0.0, 1.0
    for m in range(size):
        g1[m] = -a1 * p1 - a2 * p2
        g2[m] = -a1 * q1 - a2 * q2
        p2, p1, q2, q1 = p1, g1[m], q1, g2[m]
    start1 = np.zeros(blocks)  # y just before each block's first sample, and the one before it
    start2 = np.zeros(blocks)
    s1 = s2 = 0.0
    last1, last2 = y[:, -1].tolist(), y[:, -2].tolist()
    for j in range(1, blocks):
        e1 = last1[j - 1] + g1[-1] * s1 + g2[-1] * s2
        e2 = last2[j - 1] + g1[-2] * s1 + g2[-2] * s2
        s1, s2 = e1, e2
        start1[j], start2[j] = s1, s2
    y += start1[:, None] * g1 + start2[:, None] * g2
    return y.reshape(-1)[:n]


def _sosfilt(sos: FloatArray, x: FloatArray, zi: FloatArray) -> FloatArray:
    """`scipy.signal.sosfilt(sos, x, zi=zi)[0]` in numpy: each section as its FIR part (with the start
    state entering as the first two samples' forcing) followed by its recursion."""
    y = np.asarray(x, dtype=np.float64)
    for (b0, b1, b2, a0, a1, a2), (z0, z1) in zip(sos, zi, strict=True):
        b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
        w = b0 * y
        w[1:] += b1 * y[:-1]
        w[2:] += b2 * y[:-2]
        w[0] += z0
        if len(w) > 1:
            w[1] += z1
        y = _recursive(w, a1, a2)
    return y


def _sosfiltfilt_even(sos: FloatArray, x: FloatArray, padlen: int) -> FloatArray:
    """`scipy.signal.sosfiltfilt(sos, x, padtype='even', padlen=padlen)` in numpy."""
    ext = np.concatenate((x[padlen:0:-1], x, x[-2 : -(padlen + 2) : -1])) if padlen > 0 else x
    zi = _steady_state(sos)
    y = _sosfilt(sos, ext, zi * ext[0])
    y = _sosfilt(sos, y[::-1].copy(), zi * y[-1])[::-1]
    return y[padlen:-padlen] if padlen > 0 else y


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
    sos = _sos(float(cutoff), float(rate), int(order))
    if zero_phase:
        # A zero-phase low-pass passes a straight line unchanged, so filter the residual of the
        # least-squares line and add the line back: ramps stay exact to the ends, and the even extension
        # of the residual does not hinge on one (noisy) end sample as an odd extension would.
        index = np.arange(len(data), dtype=np.float64)
        line = np.polyval(np.polyfit(index, data, 1), index)
        padlen = min(len(data) - 1, int(np.ceil(rate / cutoff)))
        smooth = _sosfiltfilt_even(sos, data - line, padlen)
        return np.asarray(smooth + line, dtype=np.float64)
    return _sosfilt(sos, data, _steady_state(sos) * data[0])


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

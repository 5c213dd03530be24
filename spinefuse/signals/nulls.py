"""Null models behind the thresholds of the signal check (`signals.quality`) and of the force-convention
evidence (`signals.convention`): surrogate generators, thresholds from a stated false-positive rate, and
the detection power of a threshold. Every generator takes a seed or a `numpy.random.Generator`, so a
calibration is reproducible; `examples/signal_thresholds.py` runs the measurement.

A threshold set "at a false-positive rate α against a null" is the smallest value that statistics drawn
from that null reach or exceed in at most a fraction α of draws (`upper_threshold`). Each null keeps one
thing of a real signal and destroys another; what it can and cannot reject follows from that:

**Force convention** (statistics relate force to force, or force to the motion):

* *circular shifts* (`shift_correlations`): the normal force rolled against the along-travel force by
  every shift of at least one shortest vertebral wavelength. Keeps both signals' spectra and
  autocorrelation exactly, destroys their alignment. Rejects "the two forces are unrelated" for the lag
  correlation. It cannot reject a relation that is not the lag physics (cross-talk between sensor axes,
  a tilted axis mixing the normal force in): a shared cause gives the same correlation. Per recording,
  the null distribution depends on how narrowband the forces are: two periodic signals of one period have
  a random relative phase under it, so a large |r| is common by chance (on simulated scans and the real
  one the 95 % point of |r| ranged 0.29-0.97). A fixed |r| threshold therefore has no fixed
  false-positive rate; the convention evidence uses the recording's own shift null. Nor can it reject
  structure two recordings share by protocol: another subject's normal force, aligned at the scan's
  ends, passes as "related" in 17 % of pairs (randomly pre-shifted: 3.5 %).
* *phase randomisation* (`phase_randomised`): one signal's Fourier phases drawn anew, its amplitude
  spectrum kept to rounding (the mean too). A cross-check of the shift null on the lag; useless for any
  statistic that is a function of the power spectrum alone (band fraction, autocorrelation) or of the mean
  (friction), which it leaves unchanged.
* *window-mean null* (`window_mean_null`): the mean of a record-length window of a zero-mean stationary
  Gaussian process with the record's own sample autocovariance. The friction figure is a mean, which
  circular shifts and phase randomisation both keep, so only such a null could address it ("the mean
  along-travel force is its own fluctuation averaged over a finite scan"). It fails its own check: a
  record's mean is uncertain through wavelengths longer than the record, which the record's (mean-removed)
  autocovariance cannot show, so the null made from one of its own surrogates is too narrow (measured:
  46 % of zero-mean surrogates "significant" at a nominal 5 %). The convention evidence therefore does not
  test friction; the null serves the measurement of what the fixed friction threshold means. No null
  made from the recording can reject a sensor offset, thermal drift or the back's mean slope either.

**Agreement** (`quality.check_agreement`, a statistic of two signals): *independent pairs of filter-chain
noise* (`agreement_null`): each signal white noise through its own chain (`spatial_chains`: the default
filters), drawn independently. Rejects "neither signal carries anything the other does". It cannot reject
a cause both share at vertebral wavelengths (an oscillating controller moving the probe). A pattern in one
signal with noise in the other passes a little more often than 5 % (6.8 % at SNR 2, measured by
`examples/agreement_threshold.py`); the check acts only where both signals fail alone.

**Signal check** (statistics of one signal along the spine, both functions of its power spectrum alone,
so no surrogate that keeps the spectrum can ever fail a signal that passes): the null must be noise with
the spectrum of a signal *without* a vertebral pattern:

* *filter-chain noise* (`chain_noise`, `Chain`): white noise on the grid through the filters the signals
  run through (the default `authors-code` chain at scan speeds 5-40 mm/s; its cut-offs move with the
  speed). The pipeline itself puts most of such noise's power at vertebral wavelengths: the band fraction
  alone cannot reject it; the autocorrelation peak is the statistic that can.
* *red noise* (`ar1_noise`, `fit_ar1`): AR(1) noise, the classical background spectrum of a smooth
  signal. Rejected by the band fraction (power spread over all wavelengths, most above the band).
* *white noise*: rejected by both statistics at any threshold used here.

Neither statistic can reject narrowband noise inside the band (a controller oscillation, tremor, a
periodic artefact at vertebral wavelengths), nor tell a vertebral pattern from any other periodic one.

Detection power (`detection_power`) is measured on synthetic patterns with a known period
(`vertebral_pattern`: one bump per spinous process, 25-45 mm apart, or the bipolar along-travel force
over each process) passed through the same chain and mixed with filter-chain noise at a stated
signal-to-noise ratio (RMS amplitude ratio after the chain; 0 is noise alone, where power equals the
false-positive rate).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray, Int64Array
from ..errors import ConfigError
from .filters import band_filter, lowpass

Seed = int | np.random.Generator
PatternKind = Literal["probability", "force"]

DEFAULT_FPR = 0.05
"""The false-positive rate the default thresholds are set at, unless a docstring says otherwise."""


def generator(seed: Seed) -> np.random.Generator:
    """`seed` as a generator (a generator is used as it is, an int seeds a new one)."""
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _as_1d(x: npt.ArrayLike, what: str = "signal") -> FloatArray:
    data = np.asarray(x, dtype=np.float64)
    if data.ndim != 1 or data.size < 2 or not np.all(np.isfinite(data)):
        raise ConfigError(f"a {what} for a null must be a finite 1D array of at least 2 samples")
    return data


# ------------------------------------------------------------------------------------------ surrogates


def phase_randomised(x: npt.ArrayLike, count: int, seed: Seed) -> FloatArray:
    """`count` surrogates of `x` (rows) with its amplitude spectrum and new, uniformly random Fourier
    phases: the mean (zero frequency) is kept, and for an even length the Nyquist term keeps its
    magnitude with a random sign, so |rfft| of every surrogate equals that of `x` to rounding."""
    data = _as_1d(x)
    rng = generator(seed)
    spectrum = np.fft.rfft(data)
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(count, spectrum.size))
    phases[:, 0] = 0.0
    if data.size % 2 == 0:
        phases[:, -1] = np.pi * (rng.random(count) < 0.5)
    return np.asarray(np.fft.irfft(spectrum * np.exp(1j * phases), data.size, axis=1), dtype=np.float64)


def admissible_shifts(n: int, min_shift: int) -> Int64Array:
    """Circular shifts k of a record of `n` samples with `min_shift` ≤ k ≤ n − `min_shift` (at least 1)."""
    lo = max(1, int(min_shift))
    return np.arange(lo, n - lo + 1, dtype=np.int64)


def shift_correlations(a: npt.ArrayLike, b: npt.ArrayLike, min_shift: int) -> FloatArray:
    """Pearson correlation of `a` with `b` circularly shifted by every admissible shift
    (`admissible_shifts`): the null distribution of their correlation when their alignment is destroyed
    but each keeps its spectrum. Empty when the record is too short for any shift."""
    x, y = _as_1d(a), _as_1d(b)
    if x.size != y.size:
        raise ConfigError("shift_correlations needs two signals of one length")
    x, y = x - x.mean(), y - y.mean()
    scale = float(np.sqrt((x @ x) * (y @ y)))
    shifts = admissible_shifts(x.size, min_shift)
    if scale <= 0.0 or shifts.size == 0:
        return np.zeros(shifts.size)
    # c[k] = sum_t x[t] y[(t + k) mod n]
    c = np.fft.irfft(np.conj(np.fft.rfft(x)) * np.fft.rfft(y), x.size)
    return np.asarray(c[shifts] / scale, dtype=np.float64)


def window_mean_null(x: npt.ArrayLike, count: int, seed: Seed, chunk: int = 32) -> FloatArray:
    """`count` draws of the mean of a window as long as `x` of a zero-mean stationary Gaussian process
    whose autocovariance is the sample autocovariance of `x`: the null of "the mean of `x` is its own
    fluctuation" for a statistic (a mean) that circular shifts and phase randomisation both keep.

    Made as phase-randomised surrogates of `x` − mean(x) zero-padded to twice its length (a circular
    process whose autocovariance is the linear sample autocovariance of `x`), scaled back to the variance
    of `x`, of which the first len(x) samples are averaged; only the means are formed (through Parseval,
    no inverse transform per surrogate)."""
    data = _as_1d(x)
    n = data.size
    m = 2 * n
    rng = generator(seed)
    spectrum = np.fft.rfft(data - data.mean(), m)
    window = np.fft.rfft(np.r_[np.ones(n), np.zeros(n)])
    weights = np.full(spectrum.size, 2.0)
    weights[0] = weights[-1] = 1.0
    # sum_{t<n} y_t = (1/m) sum_k w_k Re(Y_k conj(H_k)); sqrt(2) restores the variance of x
    kernel = weights * np.conj(window) * np.sqrt(2.0) / (m * n)
    out = np.empty(count)
    for start in range(0, count, chunk):
        rows = min(chunk, count - start)
        phases = rng.uniform(0.0, 2.0 * np.pi, size=(rows, spectrum.size))
        phases[:, 0] = 0.0
        phases[:, -1] = np.pi * (rng.random(rows) < 0.5)
        out[start : start + rows] = np.real((spectrum * np.exp(1j * phases)) @ kernel)
    return out


def window_surrogates(x: npt.ArrayLike, count: int, seed: Seed) -> FloatArray:
    """The surrogates whose means `window_mean_null` gives (same seed, same draws), whole: for tests and
    plots of short records."""
    data = _as_1d(x)
    n = data.size
    rng = generator(seed)
    spectrum = np.fft.rfft(data - data.mean(), 2 * n)
    out = np.empty((count, n))
    for start in range(0, count, 32):
        rows = min(32, count - start)
        phases = rng.uniform(0.0, 2.0 * np.pi, size=(rows, spectrum.size))
        phases[:, 0] = 0.0
        phases[:, -1] = np.pi * (rng.random(rows) < 0.5)
        full = np.fft.irfft(spectrum * np.exp(1j * phases), 2 * n, axis=1)
        out[start : start + rows] = full[:, :n] * np.sqrt(2.0)
    return out


def fit_ar1(x: npt.ArrayLike) -> tuple[float, float]:
    """(φ, σ) of the AR(1) process x_t = φ x_{t−1} + σ e_t fitted to `x` with its linear trend removed
    (Yule-Walker: φ is the lag-1 autocorrelation, σ² = var·(1 − φ²))."""
    data = _as_1d(x)
    s = np.arange(data.size, dtype=np.float64)
    d = data - np.polyval(np.polyfit(s, data, 1), s)
    var = float(d @ d) / d.size
    if var <= 0.0:
        return 0.0, 0.0
    phi = float(np.clip((d[:-1] @ d[1:]) / (d.size * var), -0.999, 0.999))
    return phi, float(np.sqrt(var * (1.0 - phi * phi)))


def ar1_noise(n: int, count: int, phi: float, seed: Seed) -> FloatArray:
    """`count` stationary AR(1) series (rows) of `n` samples with coefficient `phi` and unit innovations."""
    if not -1.0 < phi < 1.0:
        raise ConfigError(f"an AR(1) coefficient must lie in (-1, 1), got {phi!r}")
    from scipy.signal import lfilter

    rng = generator(seed)
    e = rng.standard_normal((count, n))
    first = rng.standard_normal(count) / np.sqrt(1.0 - phi * phi)
    out, _ = lfilter([1.0], [1.0, -phi], e, axis=1, zi=(phi * first)[:, None])
    return np.asarray(out, dtype=np.float64)


@dataclass(frozen=True)
class Chain:
    """A filter chain a signal runs through, on the grid: drift removal (None: none) then low-pass, both
    in cycles/mm, zero-phase 2nd order; `clip`: then scaled by its 1st-99th percentiles and clipped to
    [0, 1], as the robust force normalisation does."""

    name: str
    lowpass_cutoff: float
    drift_cutoff: float | None = None
    clip: bool = False

    def apply(self, x: npt.ArrayLike, step_mm: float = 1.0) -> FloatArray:
        rate = 1.0 / step_mm
        cut = min(self.lowpass_cutoff, 0.45 * rate)
        if self.drift_cutoff is None:
            y = lowpass(x, cut, rate)
        else:
            y = band_filter(x, self.drift_cutoff, cut, rate)
        if self.clip:
            lo, hi = (float(v) for v in np.percentile(y, (1.0, 99.0)))
            y = np.clip((y - lo) / (hi - lo), 0.0, 1.0) if hi > lo else np.zeros_like(y)
        return np.asarray(y, dtype=np.float64)


def default_chains(speeds_mm_s: Sequence[float] = (5.0, 10.0, 20.0, 40.0)) -> tuple[Chain, ...]:
    """The default filters (`authors-code`: normalised cut-offs on a grid with one point per frame at
    30 frames/s, `spinefuse.paper`) as they run on the 1 mm grid at each scan speed: the force's drift
    removal at Wn 0.01 and low-pass at Wn 0.05 (robust normalisation), the ultrasound's low-pass at 0.05."""
    from ..paper import AUTHORS_FORCE_FILTER, AUTHORS_PAIRING_RATE_HZ, AUTHORS_US_FILTER

    chains: list[Chain] = []
    for v in speeds_mm_s:
        per_mm = 0.5 * AUTHORS_PAIRING_RATE_HZ / float(v)  # Nyquist of the frame grid [cycles/mm]
        chains.append(
            Chain(
                f"force authors-code {v:g} mm/s",
                AUTHORS_FORCE_FILTER.lowpass_cutoff * per_mm,
                AUTHORS_FORCE_FILTER.drift_cutoff * per_mm,
                clip=True,
            )
        )
        chains.append(Chain(f"us authors-code {v:g} mm/s", AUTHORS_US_FILTER.lowpass_cutoff * per_mm))
    return tuple(chains)


def chain_noise(n: int, count: int, chain: Chain, seed: Seed, step_mm: float = 1.0) -> FloatArray:
    """`count` records (rows) of white noise on a grid of `n` samples through `chain`."""
    rng = generator(seed)
    return np.stack([chain.apply(rng.standard_normal(n), step_mm) for _ in range(count)])


def vertebral_pattern(
    n: int,
    seed: Seed,
    *,
    step_mm: float = 1.0,
    spacing_mm: tuple[float, float] = (25.0, 45.0),
    jitter: float = 0.08,
    kind: PatternKind = "probability",
) -> tuple[FloatArray, float]:
    """(signal, mean spacing [mm]) of a known vertebral pattern on a grid of `n` samples: spinous
    processes at a spacing drawn uniformly from `spacing_mm`, each gap varied by a relative `jitter`
    (normal, clipped to ±3σ), a random start. 'probability': a raised-cosine bump of 0.6 spacing per
    process in [0, 1] (a frame CNN's probability over each vertebra); 'force': the along-travel reaction
    force over the same processes, −(slope of the surface), scaled to a peak of 1."""
    rng = generator(seed)
    spacing = float(rng.uniform(*spacing_mm))
    s = np.arange(n, dtype=np.float64) * step_mm
    centres = [float(rng.uniform(-spacing, 0.0))]
    while centres[-1] < s[-1] + spacing:
        gap = spacing * (1.0 + jitter * float(np.clip(rng.standard_normal(), -3.0, 3.0)))
        centres.append(centres[-1] + gap)
    half = 0.3 * spacing
    height = np.zeros(n)
    for c in centres:
        u = np.abs(s - c)
        height = np.maximum(height, np.where(u < half, 0.5 * (1.0 + np.cos(np.pi * u / half)), 0.0))
    if kind == "probability":
        return height, spacing
    along = -np.gradient(height, step_mm)
    return along / max(float(np.max(np.abs(along))), 1e-12), spacing


def mix(pattern: npt.ArrayLike, noise: npt.ArrayLike, snr: float) -> FloatArray:
    """`pattern` and `noise` (means removed) mixed so that RMS(pattern part) / RMS(noise part) = `snr`;
    `snr` 0 gives the noise alone, at unit RMS."""
    p, q = _as_1d(pattern, "pattern"), _as_1d(noise, "noise")
    p, q = p - p.mean(), q - q.mean()
    q_rms = float(np.sqrt(np.mean(q * q)))
    out = q / q_rms if q_rms > 0 else q
    if snr > 0:
        p_rms = float(np.sqrt(np.mean(p * p)))
        out = out + (snr * p / p_rms if p_rms > 0 else 0.0 * p)
    return np.asarray(out, dtype=np.float64)


# ------------------------------------------------------------------------------------------ calibration


def upper_threshold(null: npt.ArrayLike, fpr: float = DEFAULT_FPR, resolution: float | None = None) -> float:
    """The smallest threshold t that at most a fraction `fpr` of the `null` statistics reach (value ≥ t);
    with `resolution`, rounded up to a multiple of it (fewer exceed, never more)."""
    values = np.sort(np.asarray(null, dtype=np.float64).ravel())
    if values.size == 0 or not 0.0 < fpr < 1.0:
        raise ConfigError("upper_threshold needs null statistics and 0 < fpr < 1")
    allowed = int(np.floor(fpr * values.size + 1e-9))
    t = float(np.nextafter(values[values.size - allowed - 1], np.inf))
    if resolution is not None:
        t = round(float(np.ceil(t / resolution - 1e-9) * resolution), 10)
        while np.mean(values >= t) > fpr:  # guard against rounding down by the 1e-9
            t = round(t + resolution, 10)
    return t


def exceedance_rate(values: npt.ArrayLike, threshold: float) -> float:
    """Fraction of `values` at or above `threshold` (a false-positive rate on null statistics, a power
    on statistics of signals with a pattern)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    return float(np.mean(v >= threshold)) if v.size else float("nan")


def p_value(observed: float, null: npt.ArrayLike) -> float:
    """Monte-Carlo p-value of `observed` against `null` statistics, upper tail: (1 + #{null ≥ observed})
    / (1 + #null) (never 0; exact for exchangeable draws)."""
    v = np.asarray(null, dtype=np.float64).ravel()
    return float((1 + int(np.sum(v >= observed))) / (1 + v.size))


def binomial_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Clopper-Pearson interval of a rate from `k` of `n` draws."""
    from scipy.stats import beta

    a = (1.0 - level) / 2.0
    lo = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1.0 - a, k + 1, n - k))
    return lo, hi


# ---------------------------------------------------------------------------- the signal check's nulls


@dataclass(frozen=True)
class CheckStatistics:
    """The signal check's two pattern statistics of many records, with the condition each came from."""

    band_fraction: FloatArray
    autocorrelation: FloatArray
    condition: npt.NDArray[np.str_]

    def passing(self, min_band_fraction: float, min_autocorrelation: float) -> BoolArray:
        return (self.band_fraction >= min_band_fraction) & (self.autocorrelation >= min_autocorrelation)

    def rate(self, min_band_fraction: float, min_autocorrelation: float) -> float:
        return float(np.mean(self.passing(min_band_fraction, min_autocorrelation)))

    def by_condition(self, min_band_fraction: float, min_autocorrelation: float) -> dict[str, float]:
        ok = self.passing(min_band_fraction, min_autocorrelation)
        return {str(c): float(np.mean(ok[self.condition == c])) for c in dict.fromkeys(self.condition)}

    @staticmethod
    def concatenate(parts: Sequence[CheckStatistics]) -> CheckStatistics:
        return CheckStatistics(
            np.concatenate([p.band_fraction for p in parts]),
            np.concatenate([p.autocorrelation for p in parts]),
            np.concatenate([p.condition for p in parts]),
        )


def check_statistics(
    records: Sequence[FloatArray] | FloatArray,
    condition: str,
    step_mm: float = 1.0,
    band_mm: tuple[float, float] = (15.0, 60.0),
) -> CheckStatistics:
    """Band fraction and autocorrelation peak (as `quality.check_signal` measures them) of each record."""
    from .quality import pattern_statistics

    figures = [pattern_statistics(r, step_mm, band_mm)[:2] for r in records]
    bf = np.array([f[0] for f in figures], dtype=np.float64)
    ac = np.array([f[1] for f in figures], dtype=np.float64)
    return CheckStatistics(bf, ac, np.full(len(figures), condition))


NullName = Literal["chain", "ar1", "white"]


def null_statistics(
    null: NullName,
    count: int,
    seed: Seed,
    *,
    lengths_mm: Sequence[float] = (150.0, 200.0, 250.0, 300.0),
    chains: Sequence[Chain] | None = None,
    phis: Sequence[float] = (0.8, 0.9, 0.95, 0.98),
    step_mm: float = 1.0,
    band_mm: tuple[float, float] = (15.0, 60.0),
) -> CheckStatistics:
    """The check statistics of `count` records per condition of a null: 'chain' (white noise through each
    of `chains`, default `default_chains()`), 'ar1' (AR(1) noise at each of `phis`) or 'white', at each
    scan length in `lengths_mm`. Conditions are named '<null detail> <length> mm'."""
    rng = generator(seed)
    parts: list[CheckStatistics] = []
    for length in lengths_mm:
        n = round(length / step_mm) + 1
        if null == "chain":
            for chain in chains or default_chains():
                records = chain_noise(n, count, chain, rng, step_mm)
                parts.append(check_statistics(records, f"{chain.name} {length:g} mm", step_mm, band_mm))
        elif null == "ar1":
            for phi in phis:
                records = ar1_noise(n, count, phi, rng)
                parts.append(check_statistics(records, f"AR(1) φ={phi:g} {length:g} mm", step_mm, band_mm))
        else:
            records = rng.standard_normal((count, n))
            parts.append(check_statistics(records, f"white {length:g} mm", step_mm, band_mm))
    return CheckStatistics.concatenate(parts)


@dataclass(frozen=True)
class CheckThresholds:
    """Thresholds of the signal check derived from nulls (see `derive_check_thresholds`)."""

    fpr: float
    min_band_fraction: float
    """At `fpr` against red noise (AR(1)), the null the band fraction is for."""
    min_autocorrelation: float
    """Such that the whole check (both figures) passes filter-chain noise at rate `fpr`."""


def derive_check_thresholds(
    red: CheckStatistics, chain: CheckStatistics, fpr: float = DEFAULT_FPR, resolution: float = 0.01
) -> CheckThresholds:
    """Each threshold against the null it is meant to reject: the band fraction at `fpr` on red noise;
    the autocorrelation peak so that a record of filter-chain noise passes both at rate ≤ `fpr` (given
    that band-fraction threshold). Rounded up to `resolution`."""
    t_bf = upper_threshold(red.band_fraction, fpr, resolution)
    masked = np.where(chain.band_fraction >= t_bf, chain.autocorrelation, -1.0)
    t_ac = upper_threshold(masked, fpr, resolution)
    return CheckThresholds(fpr, t_bf, t_ac)


def pattern_records(
    count: int,
    seed: Seed,
    snr: float,
    *,
    chains: Sequence[Chain] | None = None,
    lengths_mm: tuple[float, float] = (150.0, 250.0),
    spacing_mm: tuple[float, float] = (25.0, 45.0),
    kind: PatternKind | None = None,
    step_mm: float = 1.0,
) -> list[tuple[str, FloatArray]]:
    """`count` records per chain of a known vertebral pattern (`vertebral_pattern`; kind 'force' for a
    chain whose name starts with 'force', 'probability' otherwise, unless `kind` says) over a length drawn
    from `lengths_mm`, passed through the chain and mixed with that chain's noise at `snr`."""
    rng = generator(seed)
    out: list[tuple[str, FloatArray]] = []
    for chain in chains or default_chains():
        shape: PatternKind = kind or ("force" if chain.name.startswith("force") else "probability")
        for _ in range(count):
            n = round(float(rng.uniform(*lengths_mm)) / step_mm) + 1
            pattern, _ = vertebral_pattern(n, rng, step_mm=step_mm, spacing_mm=spacing_mm, kind=shape)
            clean = chain.apply(pattern, step_mm)
            noise = chain.apply(rng.standard_normal(n), step_mm)
            out.append((chain.name, mix(clean, noise, snr)))
    return out


def detection_power(
    passes: Callable[[FloatArray], bool], records: Sequence[tuple[str, FloatArray]]
) -> tuple[float, dict[str, float]]:
    """(overall, per condition) fraction of `records` ((condition, signal) pairs) that `passes` accepts."""
    ok = np.array([bool(passes(x)) for _, x in records])
    names = np.array([c for c, _ in records])
    per = {str(c): float(np.mean(ok[names == c])) for c in dict.fromkeys(names)}
    return (float(np.mean(ok)) if ok.size else float("nan")), per


# ---------------------------------------------------------------------------- the agreement check's null


def spatial_chains(step_mm: float = 1.0) -> tuple[Chain, Chain]:
    """The force and ultrasound chains of the default `spatial` filters (cut-offs fixed in cycles/mm, so
    one chain serves every scan speed), the force scaled as the robust normalisation scales it."""
    from .settings import SignalSettings

    settings = SignalSettings.preset("spatial", step_mm)
    force, us = settings.force, settings.us
    return (
        Chain("force spatial", force.lowpass_cutoff, force.drift_cutoff, clip=True),
        Chain("us spatial", us.lowpass_cutoff),
    )


def agreement_null(
    count: int,
    seed: Seed,
    *,
    lengths_mm: Sequence[float] = (150.0, 200.0, 250.0, 300.0),
    chains: tuple[Chain, Chain] | None = None,
    step_mm: float = 1.0,
    band_mm: tuple[float, float] = (15.0, 60.0),
) -> dict[str, tuple[FloatArray, BoolArray]]:
    """Per scan length ('<length> mm'): the agreement statistic |r|·√mm (`quality.check_agreement`) of
    `count` independent pairs of noise through `chains` (force, ultrasound; default `spatial_chains`), and
    whether each pair's two band fractions reach the default `min_band_fraction`."""
    from .quality import SignalCheckConfig, check_agreement

    config = SignalCheckConfig(band_mm=band_mm)
    force_chain, us_chain = chains or spatial_chains(step_mm)
    rng = generator(seed)
    out: dict[str, tuple[FloatArray, BoolArray]] = {}
    for length in lengths_mm:
        n = round(length / step_mm) + 1
        forces = chain_noise(n, count, force_chain, rng, step_mm)
        uss = chain_noise(n, count, us_chain, rng, step_mm)
        checks = [check_agreement(f, u, step_mm, config) for f, u in zip(forces, uss, strict=True)]
        stats = np.array([c.statistic for c in checks], dtype=np.float64)
        banded = np.array([min(c.band_fractions.values()) >= config.min_band_fraction for c in checks])
        out[f"{length:g} mm"] = (stats, banded)
    return out

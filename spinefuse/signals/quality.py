"""Does a signal carry a vertebral pattern? The check each modality passes before a localiser uses it.

A level localiser can only find levels in a signal that oscillates with the spacing of the vertebrae. A
frame CNN that saturates on images of another appearance (≈ 0.98 on every frame) or a force channel that
only shows a contact transient gives a signal without that pattern, and a network still turns it into
confident levels. `check_signal` measures, on the signal as the localiser reads it (the filtered values on
the grid, linear trend removed):

* **band fraction**: the share of the signal's spectral power (Hann-windowed periodogram, mean and linear
  trend removed) at wavelengths inside the vertebral band, 15–60 mm along the spine by default;
* **autocorrelation peak**: the normalised autocorrelation at its highest local maximum with a lag inside
  the band; that lag is the **dominant period** [mm];
* **contrast** (ultrasound only): the robust range (5th to 95th percentile) of the probability.

The band: adult lumbar spinous processes lie ~30–45 mm apart centre to centre (vertebral body ~25–30 mm
plus disc ~10 mm; the range `spinefuse.sim.anatomy` draws from, 32–40 mm × 1.05 for men), thoracic ones
~20–25 mm, and spine phantoms and the real robotic scan in `external/spine-us/` show ~18 mm; 15 mm leaves
room below those, 60 mm above the largest adult lumbar spacing for a scan path that crosses the spine at
an angle.

Thresholds (defaults): band fraction ≥ 0.6, autocorrelation peak ≥ 0.35, ultrasound contrast ≥ 0.05. The
two pattern thresholds are set at a 5 % false-positive rate against nulls, not against the simulator
(`signals.nulls`, `examples/signal_thresholds.py`, `examples/results/signal_thresholds.md`). Both figures
are functions of the power spectrum alone, so a phase-randomised copy of a signal always gets the signal's
verdict and cannot be its null; each threshold is set against noise whose spectrum is that of a signal
without a vertebral pattern:

* the band fraction against **red noise** (AR(1), φ 0.8-0.98, 150-300 mm), the null it rejects: derived
  0.63 at 5 %; 0.6 kept (6.3 % on red noise alone, 0.3 % for the whole check). It cannot reject noise
  the filters have already confined to vertebral wavelengths: white noise through the default
  `authors-code` chain has a band fraction ≥ 0.6 in 35 % of draws.
* the autocorrelation peak against **filter-chain noise** (white noise through the default chain at
  5-40 mm/s, 150-300 mm), such that the whole check passes it at 5 %: derived 0.34; 0.35 kept (4.7 %
  [4.5, 5.0] pooled). The rate is pooled over scan lengths and speeds: short force scans at 10-20 mm/s,
  whose chain keeps mostly vertebral wavelengths (13-67 mm at 10 mm/s), pass in up to 24 % (150 mm at
  10 mm/s), scans at 5 or 40 mm/s in under 2 %.
* white noise passes in none of 4000 draws.

Neither figure can tell a vertebral pattern from narrowband noise inside the band (a controller
oscillation, a periodic artefact) or from any other periodic pattern. Detection power of the defaults on
synthetic bump trains (25-45 mm apart, 150-250 mm) through the default chains, with filter-chain noise at
an RMS signal-to-noise ratio of 0 / 0.5 / 1 / 2 / 4: 0.06 / 0.08 / 0.35 / 0.77 / 0.85 (0.97-1.00 at
SNR 2 at 10-20 mm/s; low at 40 mm/s, where the chain's low-pass erases a 25-45 mm pattern). The contrast
threshold is a least effect size, not a test: a contrast below 0.05 means the probability moves by less
than 5 % of its scale between vertebrae and gaps, and the CNN does not tell them apart.

**Agreement** (`check_agreement`, what fusion reads when neither signal passes alone): a weak pattern in
each of two signals measured by different physics is still evidence when the two line up. The figure is
the peak |r| of the force–ultrasound cross-correlation (both detrended, over the span both were sampled,
lags within a quarter of the longest band wavelength: the along-spine force is close to the derivative of
the bone's profile, a quarter period from the probability) times √(span / 1 mm): for two independent
noises r shrinks as 1/√span, so one threshold serves every scan length. Set at 5 % against pairs of
independent white noise through the default `spatial` chains (7.0 derived: 95th percentile, pooled over
150-300 mm, each length within 6.9-7.1); 7.1 kept. Each signal must also put ≥ `min_band_fraction` of its
power in the band (the red-noise test above), so a shared drift or breathing does not pass. The threshold
holds for those chains only: filters whose cut-offs move with speed (`authors-code`: 4.9-10.8 at 5-40
mm/s) have other nulls, so there the figure is reported and not acted on. A shared cause of both signals
at vertebral wavelengths (an oscillating controller moving the probe) passes it as a shared pattern would.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray
from ..checks import check_option
from ..config import Config
from ..errors import ConfigError
from ..levels.scheme import MODALITY_NAMES

Modality = Literal["force", "us"]


@dataclass(frozen=True)
class SignalCheckConfig(Config):
    """Thresholds of the signal check (see the module docstring). Presets: `default`, `off`.

    `enabled=False` still measures every figure (for the report) but no method abstains on them. Recorded
    with tuples as lists.
    """

    DICT_LISTS: ClassVar[bool] = True

    name: str = "default"
    enabled: bool = True
    band_mm: tuple[float, float] = (15.0, 60.0)
    """Wavelengths [mm] of the vertebral band along the spine (shortest, longest)."""
    min_band_fraction: float = 0.6
    """Least share [0, 1] of the signal's power inside the band. Set at a 5 % false-positive rate against
    red noise (AR(1); derived 0.63, whose rate 0.6 matches within 1.3 points: module docstring)."""
    min_autocorrelation: float = 0.35
    """Least normalised autocorrelation [-1, 1] at the dominant period. Set so that white noise through
    the default filter chain (5-40 mm/s, 150-300 mm, pooled) passes the whole check at 5 % (derived 0.34)."""
    min_contrast: float = 0.05
    """Least robust range (5th–95th percentile) of the ultrasound probability [0, 1]: an effect size, not
    set against a null."""
    min_agreement: float = 7.1
    """Least |r|·√(overlap / 1 mm) of the force–ultrasound cross-correlation peak (`check_agreement`). Set
    at a 5 % false-positive rate against pairs of independent white noise through the default `spatial`
    chains, 150-300 mm (derived 7.0; `signals.nulls.agreement_null`)."""
    contrast_percentiles: tuple[float, float] = (5.0, 95.0)

    PRESETS: ClassVar[tuple[str, ...]] = ("default", "off")
    FALSE_POSITIVE_RATE: ClassVar[float] = 0.05
    """The rate the default pattern thresholds were set at (`signals.nulls.derive_check_thresholds`)."""
    NULLS: ClassVar[dict[str, str]] = {
        "min_band_fraction": "red noise, AR(1) φ 0.8-0.98, 150-300 mm",
        "min_autocorrelation": "white noise through the default authors-code chain, 5-40 mm/s, 150-300 mm",
        "min_agreement": "independent pairs of white noise through the spatial force and ultrasound "
        "chains, 150-300 mm",
    }
    """The null each pattern threshold was set against."""

    def __post_init__(self) -> None:
        lo, hi = self.band_mm
        if not 0 < lo < hi:
            raise ConfigError(f"the vertebral band must be 0 < shortest < longest mm, got {self.band_mm!r}")
        if not 0.0 <= self.min_band_fraction <= 1.0 or not 0.0 <= self.min_contrast <= 1.0:
            raise ConfigError("min_band_fraction and min_contrast must lie in [0, 1]")
        if not self.min_agreement >= 0.0:
            raise ConfigError(f"min_agreement must be ≥ 0, got {self.min_agreement!r}")
        if not -1.0 <= self.min_autocorrelation <= 1.0:
            raise ConfigError(f"min_autocorrelation must lie in [-1, 1], got {self.min_autocorrelation!r}")
        p_lo, p_hi = self.contrast_percentiles
        if not 0.0 <= p_lo < p_hi <= 100.0:
            raise ConfigError(f"contrast percentiles must be 0 ≤ low < high ≤ 100, got {p_lo!r}, {p_hi!r}")

    @classmethod
    def preset(cls, name: str) -> SignalCheckConfig:
        """`default`: the thresholds above; `off`: the same figures measured, none acted on."""
        if check_option("signal check preset", name, cls.PRESETS) == "off":
            return cls(name="off", enabled=False)
        return cls()


@dataclass(frozen=True)
class SignalQuality(Config):
    """The check of one modality's signal: the figures measured, the thresholds, the verdict.

    `dominant_period_mm` is None when the autocorrelation has no peak inside the band; `contrast` is None
    for the force (normalised to [0, 1] by construction, its range says nothing). `reason` says, when
    `informative` is False, which figure fell short.
    """

    modality: Modality
    informative: bool
    band_fraction: float
    autocorrelation: float
    dominant_period_mm: float | None
    contrast: float | None
    n_samples: int
    length_mm: float
    thresholds: dict[str, float]
    reason: str | None = None

    @property
    def name(self) -> str:
        return MODALITY_NAMES[self.modality]

    def figures(self) -> str:
        """The measured figures in one line, e.g. for a report."""
        period = "none" if self.dominant_period_mm is None else f"{self.dominant_period_mm:.1f} mm"
        text = (
            f"band fraction {self.band_fraction:.2f}, autocorrelation peak {self.autocorrelation:.2f}, "
            f"dominant period {period}"
        )
        if self.contrast is not None:
            text += f", contrast {self.contrast:.3f}"
        return text


def _contiguous(values: FloatArray, valid: BoolArray) -> FloatArray:
    """The valid samples from the first to the last, inner gaps filled linearly."""
    ok = valid & np.isfinite(values)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return np.empty(0)
    span = np.arange(idx[0], idx[-1] + 1)
    return np.asarray(np.interp(span, idx, values[idx]), dtype=np.float64)


def _detrended(x: FloatArray) -> FloatArray:
    s = np.arange(len(x), dtype=np.float64)
    coef = np.polyfit(s, x, 1)
    return np.asarray(x - np.polyval(coef, s), dtype=np.float64)


def band_fraction(x: FloatArray, step_mm: float, band_mm: tuple[float, float]) -> float:
    """Share of the power of `x` (equally spaced by `step_mm` [mm], mean and trend already removed) at
    wavelengths inside `band_mm` [mm]: Hann-windowed periodogram, zero-padded to 8× its length."""
    n = len(x)
    m = 1 << int(np.ceil(np.log2(8 * n)))
    power = np.abs(np.fft.rfft(x * np.hanning(n), m)) ** 2
    freq = np.fft.rfftfreq(m, step_mm)
    total = float(power[1:].sum())
    if total <= 0.0:
        return 0.0
    lo, hi = band_mm
    inside = (freq >= 1.0 / hi) & (freq <= 1.0 / lo)
    return float(power[inside].sum()) / total


def autocorrelation_peak(
    x: FloatArray, step_mm: float, band_mm: tuple[float, float]
) -> tuple[float, float | None]:
    """(value, lag [mm]) of the highest local maximum of the normalised autocorrelation of `x` with a
    lag inside `band_mm` and at most half the record; (0, None) without one. The lag is refined by a
    parabola through the peak and its neighbours."""
    n = len(x)
    energy = float(x @ x)
    if energy <= 0.0:
        return 0.0, None
    spectrum = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(np.abs(spectrum) ** 2)[:n] / energy
    lo = max(1, int(np.ceil(band_mm[0] / step_mm)))
    hi = min(int(np.floor(band_mm[1] / step_mm)), n // 2, n - 2)
    best: tuple[float, float | None] = (0.0, None)
    for k in range(lo, hi + 1):
        a, b, c = acf[k - 1], acf[k], acf[k + 1]
        if b >= a and b >= c and b > best[0]:
            curve = a - 2.0 * b + c
            shift = 0.5 * (a - c) / curve if curve < 0 else 0.0
            best = (float(b), float((k + shift) * step_mm))
    return best


def pattern_statistics(
    values: npt.ArrayLike, step_mm: float, band_mm: tuple[float, float] = (15.0, 60.0)
) -> tuple[float, float, float | None]:
    """(band fraction, autocorrelation peak, dominant period [mm] or None) of an equally spaced, finite
    signal with its linear trend removed, as `check_signal` measures them (0, 0, None for a flat one):
    what `signals.nulls` computes on surrogate signals."""
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size < 4:
        return 0.0, 0.0, None
    d = _detrended(x)
    if float(np.std(d)) <= 1e-9 * max(1.0, float(np.max(np.abs(x)))):
        return 0.0, 0.0, None
    peak, period = autocorrelation_peak(d, step_mm, band_mm)
    return band_fraction(d, step_mm, band_mm), peak, period


def check_signal(
    values: npt.ArrayLike,
    step_mm: float,
    modality: Modality,
    config: SignalCheckConfig | None = None,
    valid: npt.ArrayLike | None = None,
) -> SignalQuality:
    """Check one signal sampled every `step_mm` [mm] along the spine (NaN or `valid` False: not sampled)."""
    config = config or SignalCheckConfig()
    v = np.asarray(values, dtype=np.float64).ravel()
    ok = np.ones(v.shape, dtype=bool) if valid is None else np.asarray(valid, dtype=bool).ravel()
    x = _contiguous(v, ok)
    thresholds = {
        "band_fraction": config.min_band_fraction,
        "autocorrelation": config.min_autocorrelation,
        "band_shortest_mm": config.band_mm[0],
        "band_longest_mm": config.band_mm[1],
    }
    contrast: float | None = None
    if modality == "us":
        thresholds["contrast"] = config.min_contrast
        p_lo, p_hi = config.contrast_percentiles
        contrast = float(np.percentile(x, p_hi) - np.percentile(x, p_lo)) if x.size else 0.0
    length_mm = max(len(x) - 1, 0) * step_mm
    name = MODALITY_NAMES[modality]
    needed_mm = 2.0 * config.band_mm[0]
    if length_mm < needed_mm or len(x) < 4:
        return SignalQuality(
            modality, False, 0.0, 0.0, None, contrast, len(x), length_mm, thresholds,
            f"the {name} signal spans {length_mm:.0f} mm; two periods of the shortest vertebral wavelength "
            f"({needed_mm:g} mm) are needed to see a pattern",
        )  # fmt: skip
    d = _detrended(x)
    flat = float(np.std(d)) <= 1e-9 * max(1.0, float(np.max(np.abs(x))))
    fraction = 0.0 if flat else band_fraction(d, step_mm, config.band_mm)
    peak, period = (0.0, None) if flat else autocorrelation_peak(d, step_mm, config.band_mm)
    short: list[str] = []
    if flat:
        short.append("it is flat (no variation along the scan)")
    else:
        if fraction < config.min_band_fraction:
            short.append(
                f"band fraction {fraction:.2f} < {config.min_band_fraction:g} "
                f"(power at {config.band_mm[0]:g}–{config.band_mm[1]:g} mm wavelengths)"
            )
        if period is None:
            short.append(f"no autocorrelation peak at lags {config.band_mm[0]:g}–{config.band_mm[1]:g} mm")
        elif peak < config.min_autocorrelation:
            short.append(
                f"autocorrelation peak {peak:.2f} < {config.min_autocorrelation:g} "
                f"(at the dominant period {period:.1f} mm)"
            )
    if contrast is not None and contrast < config.min_contrast:
        short.append(
            f"contrast {contrast:.3f} < {config.min_contrast:g} (p{config.contrast_percentiles[0]:g}–"
            f"p{config.contrast_percentiles[1]:g} range of the probability)"
        )
    reason = f"the {name} signal shows no vertebral pattern: " + "; ".join(short) if short else None
    return SignalQuality(
        modality, not short, fraction, peak, period, contrast, len(x), length_mm, thresholds, reason
    )


def dominant_period(quality: dict[str, SignalQuality]) -> tuple[float, str] | None:
    """(period [mm], modality name) of the informative signal with the strongest autocorrelation peak;
    None when no signal is informative."""
    usable = [q for q in quality.values() if q.informative and q.dominant_period_mm is not None]
    if not usable:
        return None
    best = max(usable, key=lambda q: q.autocorrelation)
    assert best.dominant_period_mm is not None
    return best.dominant_period_mm, best.name


AGREEMENT_PRESET = "spatial"
"""The filter preset whose force and ultrasound chains `SignalCheckConfig.min_agreement` was set against."""


@dataclass(frozen=True)
class SignalAgreement(Config):
    """Whether the force and ultrasound signals share one pattern (see the module docstring).

    `correlation` is the signed r at the peak, `lag_mm` [mm] how far along the spine the force pattern
    lies from the ultrasound's there, `statistic` = |r|·√(overlap_mm / 1 mm). `acted_on` is False where the
    threshold does not hold (other filters): the figure is reported, fusion does not use it. `reason` says
    why the signals do not agree, when they do not.
    """

    agrees: bool
    acted_on: bool
    correlation: float
    lag_mm: float
    statistic: float
    overlap_mm: float
    band_fractions: dict[str, float]
    thresholds: dict[str, float]
    reason: str | None = None

    def figures(self) -> str:
        """The measured figures in one line, e.g. for a report."""
        return (
            f"cross-correlation {self.correlation:+.2f} at {self.lag_mm:+.0f} mm over {self.overlap_mm:.0f} "
            f"mm (|r|·√mm {self.statistic:.1f})"
        )


def correlation_peak(a: FloatArray, b: FloatArray, step_mm: float, max_lag_mm: float) -> tuple[float, float]:
    """(r, lag [mm]) of the largest |r| between `a` and `b` (equally spaced by `step_mm`, same length) at
    lags up to `max_lag_mm` either way: each standardised, r(k) = Σ a[i + k]·b[i] / n (the biased estimate,
    as the autocorrelation above); (0, 0) when either is flat."""
    n = len(a)
    sa, sb = float(np.std(a)), float(np.std(b))
    if n < 2 or sa <= 0.0 or sb <= 0.0:
        return 0.0, 0.0
    za, zb = (a - a.mean()) / sa, (b - b.mean()) / sb
    most = min(int(np.floor(max_lag_mm / step_mm)), n - 1)
    full = np.correlate(za, zb, "full")[n - 1 - most : n + most] / n
    k = int(np.argmax(np.abs(full)))
    return float(full[k]), float((k - most) * step_mm)


def check_agreement(
    force: npt.ArrayLike,
    us: npt.ArrayLike,
    step_mm: float,
    config: SignalCheckConfig | None = None,
    *,
    force_valid: npt.ArrayLike | None = None,
    us_valid: npt.ArrayLike | None = None,
    acted_on: bool = True,
) -> SignalAgreement:
    """Do `force` and `us` (sampled every `step_mm` [mm] on one grid; NaN or valid False: not sampled)
    share a vertebral pattern? Measured over the span both were sampled (inner gaps filled linearly).
    `acted_on`: whether the signals come from the chains the threshold holds for."""
    config = config or SignalCheckConfig()
    f, u = (np.asarray(v, dtype=np.float64).ravel() for v in (force, us))
    both = np.isfinite(f) & np.isfinite(u)
    for valid in (force_valid, us_valid):
        if valid is not None:
            both &= np.asarray(valid, dtype=bool).ravel()
    thresholds = {"agreement": config.min_agreement, "band_fraction": config.min_band_fraction}
    x, y = _contiguous(f, both), _contiguous(u, both)
    overlap_mm = max(len(x) - 1, 0) * step_mm
    needed_mm = 2.0 * config.band_mm[0]
    if overlap_mm < needed_mm or len(x) < 4:
        return SignalAgreement(
            False, acted_on, 0.0, 0.0, 0.0, overlap_mm, {}, thresholds,
            f"the force and ultrasound signals overlap over {overlap_mm:.0f} mm; {needed_mm:g} mm are needed",
        )  # fmt: skip
    dx, dy = _detrended(x), _detrended(y)
    r, lag = correlation_peak(dx, dy, step_mm, config.band_mm[1] / 4.0)
    statistic = abs(r) * float(np.sqrt(overlap_mm))
    fractions = {
        "force": band_fraction(dx, step_mm, config.band_mm),
        "us": band_fraction(dy, step_mm, config.band_mm),
    }
    short = [
        f"{MODALITY_NAMES[m]} band fraction {v:.2f} < {config.min_band_fraction:g}"
        for m, v in fractions.items()
        if v < config.min_band_fraction
    ]
    if statistic < config.min_agreement:
        short.insert(0, f"|r|·√mm {statistic:.1f} < {config.min_agreement:g} (r {r:+.2f} at {lag:+.0f} mm)")
    reason = "the force and ultrasound signals do not agree: " + "; ".join(short) if short else None
    return SignalAgreement(not short, acted_on, r, lag, statistic, overlap_mm, fractions, thresholds, reason)

"""The vertebral-pattern check: periodic signals pass with their period, flat, noisy and dull ones fail;
force and ultrasound sharing one pattern agree, independent noises do not."""

from __future__ import annotations

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.signals import nulls
from spinefuse.signals.filters import lowpass
from spinefuse.signals.quality import (
    SignalCheckConfig,
    SignalQuality,
    autocorrelation_peak,
    check_agreement,
    check_signal,
    correlation_peak,
    dominant_period,
)


def _vertebrae(period_mm: float, length_mm: float = 220.0, noise: float = 0.3, seed: int = 0) -> np.ndarray:
    """A probability-like signal on a 1 mm grid: one bump per vertebra, plus white noise, in [0, 1]."""
    rng = np.random.default_rng(seed)
    s = np.arange(0.0, length_mm + 1.0)
    x = 0.5 + 0.4 * np.sin(2 * np.pi * s / period_mm) + noise * 0.4 * rng.normal(size=s.size)
    return np.clip(x, 0.0, 1.0)


@pytest.mark.parametrize("period", [18.0, 36.0, 45.0])
def test_a_periodic_signal_passes_with_its_period(period: float) -> None:
    q = check_signal(_vertebrae(period), 1.0, "us")
    assert q.informative and q.reason is None
    assert q.dominant_period_mm == pytest.approx(period, abs=1.0)
    assert q.band_fraction > 0.8 and q.autocorrelation > 0.5
    assert q.contrast is not None and q.contrast > 0.5
    assert q.thresholds == {
        "band_fraction": 0.6,
        "autocorrelation": 0.35,
        "band_shortest_mm": 15.0,
        "band_longest_mm": 60.0,
        "contrast": 0.05,
    }


def test_the_period_is_found_on_a_coarser_grid_and_across_gaps() -> None:
    x = _vertebrae(36.0, length_mm=240.0)[::2]  # 2 mm grid
    valid = np.ones(x.size, dtype=bool)
    valid[40:46] = False  # a frame drop the filter could not bridge
    x[40:46] = np.nan
    q = check_signal(x, 2.0, "force", valid=valid)
    assert q.informative and q.contrast is None
    assert q.dominant_period_mm == pytest.approx(36.0, abs=2.0)
    assert q.n_samples == x.size and q.length_mm == pytest.approx(2.0 * (x.size - 1))


@pytest.mark.parametrize("seed", range(10))
def test_white_noise_fails_with_its_figures(seed: int) -> None:
    x = np.random.default_rng(seed).normal(0.5, 0.2, size=221)
    q = check_signal(x, 1.0, "force")
    assert not q.informative
    assert q.band_fraction < 0.3  # ~0.1: the band holds ~10 % of a 1 mm grid's spectrum
    assert q.reason is not None and f"band fraction {q.band_fraction:.2f} < 0.6" in q.reason


def test_low_passed_noise_mostly_fails() -> None:
    """Noise smoothed like the signals (cut-off at a 15 mm wavelength) passes in a few draws only."""
    rng = np.random.default_rng(3)
    passed = sum(
        check_signal(
            lowpass(rng.normal(size=300), 1 / 15, 1.0, order=2, zero_phase=True), 1.0, "force"
        ).informative
        for _ in range(100)
    )
    assert passed <= 10


def test_a_saturated_frame_cnn_fails() -> None:
    """0.98 on every frame: no variation, no contrast."""
    q = check_signal(np.full(221, 0.98), 1.0, "us")
    assert not q.informative
    assert q.contrast == pytest.approx(0.0) and q.band_fraction == 0.0 and q.dominant_period_mm is None
    assert q.reason is not None and "flat" in q.reason and "contrast 0.000 < 0.05" in q.reason


def test_a_periodic_probability_without_contrast_fails_on_contrast_only() -> None:
    x = 0.98 + 0.01 * np.sin(2 * np.pi * np.arange(221.0) / 36.0)
    q = check_signal(x, 1.0, "us")
    assert q.band_fraction > 0.9 and q.autocorrelation > 0.5  # periodic, but the CNN barely moves
    assert not q.informative and q.contrast == pytest.approx(0.02, abs=0.002)
    assert q.reason is not None and "contrast 0.020 < 0.05" in q.reason and "band fraction" not in q.reason
    # the same shape as a force signal passes: its range is set by the normalisation
    assert check_signal(x, 1.0, "force").informative


def test_too_short_a_scan_cannot_show_a_pattern() -> None:
    q = check_signal(_vertebrae(18.0, length_mm=25.0), 1.0, "force")
    assert not q.informative and q.length_mm == pytest.approx(25.0)
    assert q.reason is not None and "spans 25 mm" in q.reason


def test_autocorrelation_peak_of_a_pure_sinusoid() -> None:
    s = np.arange(300.0)
    x = np.sin(2 * np.pi * s / 25.0)
    value, lag = autocorrelation_peak(x, 1.0, (15.0, 60.0))
    assert lag == pytest.approx(25.0, abs=0.3) and value == pytest.approx(1 - 25 / 300, abs=0.03)
    assert autocorrelation_peak(np.zeros(100), 1.0, (15.0, 60.0)) == (0.0, None)


def test_dominant_period_prefers_the_clearer_informative_signal() -> None:
    clear = check_signal(_vertebrae(20.0, noise=0.1), 1.0, "us")
    noisy = check_signal(_vertebrae(36.0, noise=1.0, seed=2), 1.0, "force")
    flat = check_signal(np.full(221, 0.5), 1.0, "force")
    assert clear.autocorrelation > noisy.autocorrelation
    assert dominant_period({"force": noisy, "us": clear}) == (pytest.approx(20.0, abs=1.0), "ultrasound")
    assert dominant_period({"force": flat}) is None
    assert isinstance(clear, SignalQuality) and clear.to_dict()["modality"] == "us"


def test_config_presets_and_validation() -> None:
    assert SignalCheckConfig.preset("default") == SignalCheckConfig()
    off = SignalCheckConfig.preset("off")
    assert not off.enabled and off.to_dict()["band_mm"] == [15.0, 60.0]
    # off still measures: the verdict is the same, only analyze does not act on it
    assert not check_signal(np.full(221, 0.98), 1.0, "us", off).informative
    with pytest.raises(ConfigError, match="unknown signal check preset"):
        SignalCheckConfig.preset("lenient")
    with pytest.raises(ConfigError, match="vertebral band"):
        SignalCheckConfig(band_mm=(60.0, 15.0))
    with pytest.raises(ConfigError, match="min_autocorrelation"):
        SignalCheckConfig(min_autocorrelation=2.0)


def test_pattern_statistics_are_the_checks_figures() -> None:
    """What `signals.nulls` measures on surrogates is what the check measures on a signal."""
    from spinefuse.signals.quality import pattern_statistics

    x = _vertebrae(30.0, noise=0.5, seed=4)
    q = check_signal(x, 1.0, "force")
    bf, ac, period = pattern_statistics(x, 1.0)
    assert (bf, ac, period) == (q.band_fraction, q.autocorrelation, q.dominant_period_mm)
    assert pattern_statistics(np.full(50, 0.3), 1.0) == (0.0, 0.0, None)


def _shared_pattern(n: int, seed: int, snr: float) -> tuple[np.ndarray, np.ndarray]:
    """A force and a probability over the same spinous processes, each through its spatial chain and mixed
    with its own chain's noise at `snr`."""
    rng = np.random.default_rng(seed)
    force_chain, us_chain = nulls.spatial_chains()
    force, _ = nulls.vertebral_pattern(n, seed, spacing_mm=(36.0, 36.0), jitter=0.0, kind="force")
    prob, _ = nulls.vertebral_pattern(n, seed, spacing_mm=(36.0, 36.0), jitter=0.0)
    f = nulls.mix(force_chain.apply(force), force_chain.apply(rng.standard_normal(n)), snr)
    u = nulls.mix(us_chain.apply(prob), us_chain.apply(rng.standard_normal(n)), snr)
    return f, u


def test_a_shared_pattern_agrees_a_quarter_period_apart() -> None:
    f, u = _shared_pattern(241, 3, snr=4.0)
    agreement = check_agreement(f, u, 1.0)
    assert agreement.agrees and agreement.acted_on and agreement.reason is None
    # the along-travel force is minus the slope of the bone's profile: a quarter of the 36 mm period away
    assert abs(abs(agreement.lag_mm) - 9.0) <= 2.0
    assert abs(agreement.correlation) > 0.7
    assert agreement.statistic == pytest.approx(abs(agreement.correlation) * np.sqrt(240.0))
    assert agreement.overlap_mm == 240.0 and set(agreement.band_fractions) == {"force", "us"}
    # the lag has the sign of where the force pattern lies: shifting the force moves it by as much
    moved = check_agreement(np.roll(f, 5), u, 1.0)
    assert moved.lag_mm == pytest.approx(agreement.lag_mm + 5.0)


def test_independent_noises_do_not_agree_and_say_why() -> None:
    force_chain, us_chain = nulls.spatial_chains()
    rng = np.random.default_rng(0)
    verdicts = [
        check_agreement(
            force_chain.apply(rng.standard_normal(201)), us_chain.apply(rng.standard_normal(201)), 1.0
        )
        for _ in range(200)
    ]
    assert sum(v.agrees for v in verdicts) <= 20  # 5 % expected, 10 % allowed
    refused = next(v for v in verdicts if not v.agrees)
    assert refused.reason is not None and refused.reason.startswith(
        "the force and ultrasound signals do not agree"
    )


def test_agreement_is_measured_where_both_were_sampled() -> None:
    f, u = _shared_pattern(241, 5, snr=4.0)
    u_gappy = u.copy()
    u_gappy[:60] = np.nan
    valid = np.ones(241, dtype=bool)
    valid[200:] = False
    agreement = check_agreement(f, u_gappy, 1.0, force_valid=valid)
    assert agreement.overlap_mm == 139.0 and agreement.agrees
    short = check_agreement(f[:20], u[:20], 1.0)
    assert not short.agrees and short.reason is not None and "overlap over 19 mm" in short.reason
    # a drift shared by both is not a vertebral pattern: the band fractions refuse it
    drift = np.linspace(0.0, 1.0, 241) ** 2
    assert not check_agreement(drift, drift, 1.0).agrees


def test_correlation_peak_finds_a_known_shift() -> None:
    x = np.sin(2 * np.pi * np.arange(300) / 40.0) + 0.1 * np.random.default_rng(1).standard_normal(300)
    r, lag = correlation_peak(np.roll(x, 7), x, 1.0, 15.0)
    assert lag == 7.0 and r > 0.9
    r, lag = correlation_peak(-x, x, 0.5, 15.0)  # an inverted copy: r near −1 at no lag
    assert lag == 0.0 and r < -0.95
    assert correlation_peak(np.zeros(50), x[:50], 1.0, 15.0) == (0.0, 0.0)

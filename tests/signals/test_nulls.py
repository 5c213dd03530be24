"""The null models behind the signal-check and force-convention thresholds: surrogates are deterministic
and keep what they promise to keep, a threshold set at 5 % holds 5 % on fresh draws, and the check has
power on a known vertebral pattern (and only the false-positive rate on noise)."""

from __future__ import annotations

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.signals import nulls
from spinefuse.signals.convention import ConventionConfig, lag_evidence
from spinefuse.signals.quality import SignalCheckConfig, check_signal, pattern_statistics

FORCE_20 = nulls.Chain("force 20 mm/s", 0.75 / 20.0, 0.15 / 20.0, clip=True)
US_10 = nulls.Chain("us 10 mm/s", 0.75 / 10.0)


def _interval_holds(k: int, n: int, rate: float = 0.05, level: float = 0.99) -> bool:
    lo, hi = nulls.binomial_interval(k, n, level)
    return lo <= rate <= hi


# ------------------------------------------------------------------------------------------ surrogates


@pytest.mark.parametrize("n", [255, 256])
def test_phase_randomisation_keeps_the_amplitude_spectrum_and_is_seeded(n: int) -> None:
    x = np.cumsum(np.random.default_rng(1).standard_normal(n))
    surrogates = nulls.phase_randomised(x, 8, seed=3)
    assert surrogates.shape == (8, n)
    amplitude = np.abs(np.fft.rfft(x))
    assert np.max(np.abs(np.abs(np.fft.rfft(surrogates, axis=1)) - amplitude)) < 1e-9
    np.testing.assert_allclose(surrogates.mean(axis=1), x.mean(), atol=1e-9)  # the mean is kept
    np.testing.assert_array_equal(surrogates, nulls.phase_randomised(x, 8, seed=3))
    assert not np.allclose(surrogates, nulls.phase_randomised(x, 8, seed=4))
    assert np.max(np.abs(surrogates[0] - x)) > 0.1 * np.ptp(x)  # the phases did change


def test_spectral_statistics_are_blind_to_phase_randomisation() -> None:
    """Why the signal check's null cannot be a phase-randomised copy of the signal: its figures stay."""
    s = np.arange(221.0)
    x = np.sin(2 * np.pi * s / 36.0) + 0.3 * np.random.default_rng(0).standard_normal(s.size)
    figures = pattern_statistics(x, 1.0)
    for y in nulls.phase_randomised(x - np.polyval(np.polyfit(s, x, 1), s), 3, seed=0):
        other = pattern_statistics(y, 1.0)
        assert other[0] == pytest.approx(figures[0], abs=0.05)  # band fraction: the same power spectrum


def test_circular_shift_correlations_are_the_rolled_correlations() -> None:
    rng = np.random.default_rng(2)
    a, b = rng.standard_normal(120), rng.standard_normal(120)
    r = nulls.shift_correlations(a, b, 15)
    shifts = nulls.admissible_shifts(120, 15)
    assert shifts[0] == 15 and shifts[-1] == 105 and r.size == shifts.size
    expected = [np.corrcoef(a, np.roll(b, -int(k)))[0, 1] for k in shifts]
    np.testing.assert_allclose(r, expected, atol=1e-12)
    assert nulls.shift_correlations(a[:20], b[:20], 15).size == 0


def test_window_mean_null_is_the_mean_of_its_surrogates() -> None:
    x = np.cumsum(np.random.default_rng(5).standard_normal(300)) + 4.0
    means = nulls.window_mean_null(x, 40, seed=9)
    whole = nulls.window_surrogates(x, 40, seed=9)
    np.testing.assert_allclose(means, whole.mean(axis=1), atol=1e-12)
    np.testing.assert_array_equal(means, nulls.window_mean_null(x, 40, seed=9))
    assert abs(float(np.mean(means))) < 3 * float(np.std(means))  # zero-mean null, whatever the mean of x
    np.testing.assert_allclose(np.mean(whole.var(axis=1)), x.var(), rtol=0.5)


def test_ar1_fit_recovers_the_coefficient() -> None:
    series = nulls.ar1_noise(5000, 1, 0.9, seed=0)[0]
    phi, sigma = nulls.fit_ar1(series)
    assert phi == pytest.approx(0.9, abs=0.02) and sigma == pytest.approx(1.0, abs=0.05)
    with pytest.raises(ConfigError):
        nulls.ar1_noise(10, 1, 1.0, seed=0)


@pytest.mark.parametrize("kind", ["probability", "force"])
def test_a_vertebral_pattern_has_its_spacing(kind: nulls.PatternKind) -> None:
    x, spacing = nulls.vertebral_pattern(241, seed=4, kind=kind)
    assert 25.0 <= spacing <= 45.0
    again, _ = nulls.vertebral_pattern(241, seed=4, kind=kind)
    np.testing.assert_array_equal(x, again)
    q = check_signal(x, 1.0, "force")
    assert q.informative and q.dominant_period_mm == pytest.approx(spacing, rel=0.12)


# ------------------------------------------------------------------------------------------ calibration


def test_upper_threshold_counts_and_rounds_up() -> None:
    values = np.arange(100) / 100.0
    assert nulls.upper_threshold(values, 0.05) == pytest.approx(0.94, abs=1e-9)
    assert nulls.exceedance_rate(values, nulls.upper_threshold(values, 0.05)) <= 0.05
    assert nulls.upper_threshold(values, 0.05, resolution=0.01) == pytest.approx(0.95)
    assert nulls.p_value(2.0, values) == pytest.approx(1 / 101)
    assert nulls.binomial_interval(0, 10)[0] == 0.0 and nulls.binomial_interval(10, 10)[1] == 1.0
    with pytest.raises(ConfigError):
        nulls.upper_threshold(values, 0.0)


def test_a_threshold_set_at_5_percent_holds_on_fresh_surrogates() -> None:
    """The autocorrelation peak of filter-chain noise: the threshold at 5 % from one set of draws (many, so
    that the quantile's own error is small) gives a false-positive rate on fresh draws whose interval
    holds 5 %."""
    derive = nulls.null_statistics("chain", 1000, seed=0, lengths_mm=(200.0,), chains=(FORCE_20,))
    fresh = nulls.null_statistics("chain", 300, seed=1, lengths_mm=(200.0,), chains=(FORCE_20,))
    t = nulls.upper_threshold(derive.autocorrelation, 0.05)
    assert nulls.exceedance_rate(derive.autocorrelation, t) <= 0.05
    k = int(np.sum(fresh.autocorrelation >= t))
    assert _interval_holds(k, fresh.autocorrelation.size), k


def test_the_default_check_holds_about_5_percent_on_its_nulls() -> None:
    """The default thresholds (0.6, 0.35) against the pooled default filter chains (5-40 mm/s, 150-300 mm)
    and red noise; small counts (examples/signal_thresholds.py measures with 1000 per condition)."""
    config = SignalCheckConfig()
    chain = nulls.null_statistics("chain", 25, seed=7)
    red = nulls.null_statistics("ar1", 25, seed=8)
    passing = chain.passing(config.min_band_fraction, config.min_autocorrelation)
    assert _interval_holds(int(passing.sum()), passing.size), passing.mean()
    assert red.rate(config.min_band_fraction, config.min_autocorrelation) < 0.05
    derived = nulls.derive_check_thresholds(red, chain)
    assert derived.min_band_fraction == pytest.approx(config.min_band_fraction, abs=0.08)
    assert derived.min_autocorrelation == pytest.approx(config.min_autocorrelation, abs=0.06)


def test_power_on_a_clean_pattern_and_on_noise_alone() -> None:
    config = SignalCheckConfig()

    def passes(x: np.ndarray) -> bool:
        return check_signal(x, 1.0, "force", config).informative

    chains = (FORCE_20, US_10)
    strong, _ = nulls.detection_power(passes, nulls.pattern_records(60, 11, 4.0, chains=chains))
    assert strong >= 0.9
    noise_only, _ = nulls.detection_power(passes, nulls.pattern_records(150, 12, 0.0, chains=chains))
    null = nulls.null_statistics("chain", 150, seed=13, lengths_mm=(150.0, 250.0), chains=chains)
    fpr = null.rate(config.min_band_fraction, config.min_autocorrelation)
    k = round(noise_only * 300)
    lo, hi = nulls.binomial_interval(k, 300, 0.99)
    assert lo <= fpr <= hi, (noise_only, fpr)


def test_the_lag_test_holds_its_rate_on_unrelated_forces() -> None:
    """Two independent band-limited force records: the lag evidence claims a convention (weak or strong)
    at about its 5 %, strong ones at about 1 %."""
    config = ConventionConfig()
    chain = nulls.Chain("vertebral band", 1 / 15.0, 1 / 80.0)
    along = nulls.chain_noise(200, 300, chain, seed=20)
    normal = nulls.chain_noise(200, 300, chain, seed=21)
    steady = np.ones(200, dtype=bool)
    claims = [lag_evidence(a, b, steady, config).strength for a, b in zip(along, normal, strict=True)]
    assert _interval_holds(sum(c != "none" for c in claims), len(claims))
    assert sum(c == "strong" for c in claims) <= 0.03 * len(claims)


def test_the_agreement_threshold_holds_about_5_percent_on_its_null() -> None:
    null = nulls.agreement_null(300, 11, lengths_mm=(150.0, 300.0))
    assert set(null) == {"150 mm", "300 mm"}
    stats = np.concatenate([v for v, _ in null.values()])
    # √mm scaling: one threshold for both lengths (the 95th percentiles within 1 of each other)
    p95 = [float(np.percentile(v, 95)) for v, _ in null.values()]
    assert abs(p95[0] - p95[1]) < 1.0
    derived = nulls.upper_threshold(stats, 0.05, 0.1)
    assert abs(derived - SignalCheckConfig().min_agreement) <= 0.8
    assert 0.02 <= nulls.exceedance_rate(stats, SignalCheckConfig().min_agreement) <= 0.08
    # the spatial chains are the default filters' cut-offs
    force_chain, us_chain = nulls.spatial_chains()
    assert force_chain.lowpass_cutoff == pytest.approx(1 / 15) and force_chain.drift_cutoff == pytest.approx(
        1 / 150
    )
    assert force_chain.clip and us_chain.drift_cutoff is None

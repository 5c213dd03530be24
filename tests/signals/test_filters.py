"""The filters of both signals: gain at the cut-off (every force preset), phase, drift removal, limits."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from spinefuse.errors import ConfigError
from spinefuse.signals.filters import band_filter, lowpass, remove_drift
from spinefuse.signals.force_config import ForceFilterConfig

FloatArray = npt.NDArray[np.float64]


# ------------------------------------------------------------------------------------ filter responses


def _gain(y: FloatArray, freq: float, rate: float) -> float:
    """Amplitude of the `freq` sinusoid in the middle half of `y` (least squares), for unit input."""
    n = len(y)
    t = np.arange(n) / rate
    mid = slice(n // 4, 3 * n // 4)
    design = np.c_[np.sin(2 * np.pi * freq * t), np.cos(2 * np.pi * freq * t)][mid]
    coef, *_ = np.linalg.lstsq(design, y[mid], rcond=None)
    return float(np.hypot(*coef))


def _sine(freq: float, rate: float, periods: float = 60.0) -> FloatArray:
    t = np.arange(int(periods / freq * rate)) / rate
    return np.sin(2 * np.pi * freq * t)


def _cutoffs_and_rates(name: str) -> list[tuple[str, float, float]]:
    """(stage, cut-off, sample rate) pairs in one unit, as the preset's filters are designed."""
    cfg = ForceFilterConfig.preset(name)
    if cfg.normalised:  # Wn: fractions of Nyquist, i.e. a cut-off in units of a rate of 2
        return [("drift", cfg.drift_cutoff, 2.0), ("lowpass", cfg.lowpass_cutoff, 2.0)]
    rate = 500.0 if cfg.domain == "time" else 1.0  # the simulator's F/T rate, or a 1 mm grid
    return [("drift", cfg.drift_cutoff, rate), ("lowpass", cfg.lowpass_cutoff, rate)]


@pytest.mark.parametrize("name", ["paper", "authors-code", "spatial", "paper-causal"])
def test_gain_at_the_cut_off(name: str) -> None:
    """2nd-order Butterworth: 1/√2 at the cut-off per pass; forward-backward (sosfiltfilt) squares it."""
    cfg = ForceFilterConfig.preset(name)
    expected = 0.5 if cfg.zero_phase else 1 / np.sqrt(2)
    for stage, cutoff, rate in _cutoffs_and_rates(name):
        x = _sine(cutoff, rate)
        low = lowpass(x, cutoff, rate, order=cfg.order, zero_phase=cfg.zero_phase)
        assert _gain(low, cutoff, rate) == pytest.approx(expected, abs=0.01), stage
        # the drift stage subtracts that low-pass: what is left at its cut-off is 1 - H
        if cfg.zero_phase:
            kept = remove_drift(x, cutoff, rate, order=cfg.order, zero_phase=True)
            assert _gain(kept, cutoff, rate) == pytest.approx(0.5, abs=0.01), stage


def test_zero_phase_gain_far_from_the_cut_off() -> None:
    rate = 500.0
    assert _gain(lowpass(_sine(0.03, rate, 20), 0.3, rate), 0.03, rate) == pytest.approx(1.0, abs=0.01)
    assert _gain(lowpass(_sine(3.0, rate), 0.3, rate), 3.0, rate) < 0.001


def _phase(y: FloatArray, freq: float, rate: float) -> float:
    """Phase [rad] of the `freq` sinusoid in the middle half of `y`, relative to sin(2π f t)."""
    t = np.arange(len(y)) / rate
    mid = slice(len(y) // 4, 3 * len(y) // 4)
    design = np.c_[np.sin(2 * np.pi * freq * t), np.cos(2 * np.pi * freq * t)][mid]
    (a, b), *_ = np.linalg.lstsq(design, y[mid], rcond=None)
    return float(np.arctan2(b, a))


def test_causal_filter_lags_and_zero_phase_does_not() -> None:
    rate, freq = 500.0, 0.05
    x = _sine(freq, rate, 30)
    assert _phase(lowpass(x, 0.3, rate), freq, rate) == pytest.approx(0.0, abs=1e-3)
    lag_s = -_phase(lowpass(x, 0.3, rate, zero_phase=False), freq, rate) / (2 * np.pi * freq)
    assert lag_s == pytest.approx(np.sqrt(2) / (2 * np.pi * 0.3), rel=0.05)  # ~0.75 s group delay


def test_drift_removal_removes_a_slow_ramp() -> None:
    rate = 500.0
    t = np.arange(int(15 * rate)) / rate
    ramp = 3.0 + 0.4 * t  # 6 N over a 15 s recording
    wiggle = 0.5 * np.sin(2 * np.pi * 1.0 * t)
    assert np.max(np.abs(remove_drift(ramp, 0.05, rate))) < 1e-9
    out = band_filter(ramp + wiggle, 0.05, 3.0, rate)
    assert np.max(np.abs(out - lowpass(wiggle, 3.0, rate))[500:-500]) < 0.05


def test_filters_refuse_cut_offs_beyond_nyquist() -> None:
    with pytest.raises(ConfigError):
        lowpass(np.zeros(100), 30.0, 50.0)


# ------------------------------------------------------------------------- numpy filters against scipy


@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("wn", [0.0002, 0.0012, 0.05, 0.6])
def test_the_numpy_filters_equal_scipys(order: int, wn: float) -> None:
    """Design (orders 1–2 in closed form, 3 via scipy), steady-state start, causal and zero-phase passes
    agree with scipy.signal's butter, sosfilt_zi, sosfilt and sosfiltfilt; the design is cached."""
    from scipy.signal import butter, sosfilt, sosfilt_zi, sosfiltfilt

    from spinefuse.signals import filters

    ref = butter(order, wn, output="sos")
    mine = filters._sos(wn, 2.0, order)
    np.testing.assert_allclose(mine, ref, rtol=1e-13, atol=1e-300)
    assert filters._sos(wn, 2.0, order) is mine
    np.testing.assert_allclose(filters._steady_state(mine), sosfilt_zi(ref), rtol=1e-9)
    rng = np.random.default_rng(order)
    for n in (3, 10, 257, 6000):
        x = np.cumsum(rng.standard_normal(n))
        pad = min(n - 1, int(np.ceil(2.0 / wn)))
        scale = float(np.max(np.abs(x)))
        zero_phase = sosfiltfilt(ref, x, padtype="even", padlen=pad)
        np.testing.assert_allclose(filters._sosfiltfilt_even(mine, x, pad), zero_phase, atol=1e-9 * scale)
        causal = sosfilt(ref, x, zi=sosfilt_zi(ref) * x[0])[0]
        zi = filters._steady_state(mine) * x[0]
        np.testing.assert_allclose(filters._sosfilt(mine, x, zi), causal, atol=1e-9 * scale)


def test_filtering_imports_no_scipy() -> None:
    """The presets' 2nd-order filters run without scipy.signal (~0.6 s to import)."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from spinefuse.signals.filters import band_filter, lowpass\n"
        "x = np.random.default_rng(0).standard_normal(5000)\n"
        "band_filter(x, 0.05, 0.3, 500.0); lowpass(x, 0.3, 500.0, zero_phase=False)\n"
        "print(sorted(m for m in sys.modules if m.startswith('scipy')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "[]"

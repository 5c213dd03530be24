"""The ultrasound signal: the paper's 0.3 Hz low-pass on the frame clock, frame drops, the grid, real data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from scipy.signal import find_peaks

from spinefuse.errors import ConfigError, SignalError
from spinefuse.io import open_session
from spinefuse.io.session import ScalarTrack
from spinefuse.signals.grid import SpatialGrid, resample
from spinefuse.signals.ultrasound import (
    UltrasoundFilterConfig,
    as_grid,
    session_ultrasound_signal,
    ultrasound_signal,
    ultrasound_signal_from_track,
)

FPS = 30.0
SPEED_MM_S = 20.0
T0_NS = 1_700_000_000_000_000_000


def _frames(
    duration_s: float, fps: float = FPS, jitter_ms: float = 0.0, seed: int = 0
) -> npt.NDArray[np.int64]:
    t = np.arange(0.0, duration_s, 1.0 / fps)
    t = t + np.random.default_rng(seed).normal(0.0, jitter_ms * 1e-3, len(t))
    return T0_NS + np.round(np.sort(t) * 1e9).astype(np.int64)


def _seconds(t_ns: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    return (t_ns - T0_NS).astype(np.float64) / 1e9


def _amplitude(t_s: npt.NDArray[np.float64], x: npt.NDArray[np.float64], f_hz: float) -> float:
    """Least-squares amplitude of the f_hz sinusoid in x (with an offset)."""
    design = np.column_stack(
        [np.sin(2 * np.pi * f_hz * t_s), np.cos(2 * np.pi * f_hz * t_s), np.ones_like(t_s)]
    )
    coef, *_ = np.linalg.lstsq(design, x, rcond=None)
    return float(np.hypot(coef[0], coef[1]))


def _sine_gain(f_hz: float, config: UltrasoundFilterConfig, duration_s: float = 80.0) -> float:
    """Gain at f_hz of the signal on a 2 mm grid (middle half, away from the ends)."""
    t = _frames(duration_s)
    ts = _seconds(t)
    p = 0.5 + 0.25 * np.sin(2 * np.pi * f_hz * ts)
    s = SPEED_MM_S * ts
    grid = np.arange(0.0, s[-1], 2.0)
    signal = ultrasound_signal(t, p, s, grid, config)
    mid = (grid > s[-1] / 4) & (grid < 3 * s[-1] / 4)
    return _amplitude(grid[mid] / SPEED_MM_S, signal.values[mid], f_hz) / 0.25


def test_zero_phase_gain_at_the_cutoff_is_one_half() -> None:
    # averaging the three frames of a 2 mm cell costs < 1 % at 0.3 Hz
    assert _sine_gain(0.3, UltrasoundFilterConfig()) == pytest.approx(0.5, abs=0.01)


def test_causal_gain_at_the_cutoff_is_one_over_root_two() -> None:
    assert _sine_gain(0.3, UltrasoundFilterConfig.preset("paper-causal")) == pytest.approx(2**-0.5, abs=0.01)


def test_passband_passes_and_stopband_stops() -> None:
    assert _sine_gain(0.03, UltrasoundFilterConfig()) == pytest.approx(1.0, abs=0.01)
    assert _sine_gain(3.0, UltrasoundFilterConfig()) < 1e-3


def test_presets_and_recorded_config() -> None:
    assert UltrasoundFilterConfig.preset("paper").lowpass_cutoff == 0.3
    assert set(UltrasoundFilterConfig.PRESETS) == {"paper", "paper-causal", "authors-code", "spatial"}
    t = _frames(20.0)
    ts = _seconds(t)
    flat = 0.5 + 0 * ts
    grid = np.arange(0.0, 390.0, 1.0)
    signal = ultrasound_signal(t, flat, SPEED_MM_S * ts, grid)
    assert signal.config["name"] == "paper" and signal.config["cutoff_unit"] == "Hz"
    assert signal.config["effective"]["frame_rate_hz"] == pytest.approx(FPS, rel=1e-3)
    assert signal.config["effective"]["lowpass_cutoff_cycles_per_mm"] == pytest.approx(
        0.3 / SPEED_MM_S, rel=1e-3
    )
    assert signal.source == "frames" and signal.config["stride"] == 1
    np.testing.assert_allclose(signal.values[signal.valid], 0.5, atol=1e-9)
    # the authors' code: Wn = 0.05 of the Nyquist of a grid with one point per frame (0.667 mm at 20 mm/s)
    authors = ultrasound_signal(t, flat, SPEED_MM_S * ts, grid, UltrasoundFilterConfig.preset("authors-code"))
    step = SPEED_MM_S / FPS
    assert authors.config["effective"]["lowpass_cutoff_cycles_per_mm"] == pytest.approx(
        0.05 * 0.5 / step, rel=1e-2
    )
    assert authors.config["effective"]["lowpass_cutoff_hz"] == pytest.approx(0.05 * FPS / 2, rel=1e-2)
    np.testing.assert_allclose(authors.values[authors.valid], 0.5, atol=1e-9)
    with pytest.raises(ConfigError, match="unknown ultrasound filter preset"):
        UltrasoundFilterConfig.preset("fast")
    with pytest.raises(ConfigError, match="Nyquist"):
        ultrasound_signal(t, flat, SPEED_MM_S * ts, grid, UltrasoundFilterConfig(lowpass_cutoff=20.0))
    with pytest.raises(ConfigError, match=r"in \(0, 1\)"):
        UltrasoundFilterConfig(normalised=True, lowpass_cutoff=1.5)


def test_spatial_and_time_domain_agree_at_constant_speed() -> None:
    t = _frames(30.0)
    ts = _seconds(t)
    p = 0.5 + 0.3 * np.sin(2 * np.pi * 0.1 * ts)
    grid = np.arange(0.0, 600.0, 1.0)
    in_time = ultrasound_signal(t, p, SPEED_MM_S * ts, grid)
    in_space = ultrasound_signal(
        t, p, SPEED_MM_S * ts, grid, UltrasoundFilterConfig(domain="space", lowpass_cutoff=0.3 / SPEED_MM_S)
    )
    mid = (grid > 100) & (grid < 500)
    assert np.max(np.abs(in_time.values[mid] - in_space.values[mid])) < 0.005


def test_irregular_frames_and_short_drops_are_bridged() -> None:
    duration = 30.0
    regular = _frames(duration)
    jittered = _frames(duration, jitter_ms=3.0, seed=1)

    def prob(t: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        return 0.5 + 0.3 * np.sin(2 * np.pi * 0.12 * _seconds(t))

    dropped = np.ones(len(jittered), dtype=bool)
    dropped[300:306] = False  # a 0.2 s burst of lost frames
    dropped[::17] = False  # and single drops
    t_d = jittered[dropped]
    grid = np.arange(0.0, SPEED_MM_S * duration, 1.0)
    ref = ultrasound_signal(regular, prob(regular), SPEED_MM_S * _seconds(regular), grid)
    got = ultrasound_signal(t_d, prob(t_d), SPEED_MM_S * _seconds(t_d), grid)
    both = ref.valid & got.valid
    assert both.sum() >= ref.valid.sum() - 2
    assert np.max(np.abs(ref.values[both] - got.values[both])) < 0.01


def test_long_holes_make_cells_invalid_and_nonfinite_samples_are_dropped() -> None:
    t = _frames(20.0)
    ts = _seconds(t)
    keep = (ts < 8.0) | (ts > 10.0)  # a 2 s hole
    p = 0.5 + 0.1 * np.sin(ts)
    p[5] = np.nan
    grid = np.arange(0.0, 400.0, 1.0)
    signal = ultrasound_signal(t[keep], p[keep], SPEED_MM_S * ts[keep], grid)
    hole = (grid > 165) & (grid < 195)
    assert not signal.valid[hole].any()
    assert np.isnan(signal.values[hole]).all()
    assert signal.valid[(grid > 10) & (grid < 150)].all()
    assert not signal.valid[grid > SPEED_MM_S * ts[-1] + 1].any()  # beyond the scan


def test_grid_positions_become_a_spatial_grid() -> None:
    grid = as_grid(np.arange(2.0, 12.0, 0.5))
    assert grid == SpatialGrid(2.0, 0.5, 20)
    assert as_grid(grid) is grid
    with pytest.raises(ConfigError, match="equally spaced"):
        as_grid(np.array([0.0, 1.0, 3.0]))


def test_bad_inputs() -> None:
    t = _frames(2.0)
    with pytest.raises(ConfigError, match="one value per frame"):
        ultrasound_signal(t, np.zeros(len(t) - 1), np.zeros(len(t)), np.arange(3.0))
    with pytest.raises(SignalError, match="at least 2 frames"):
        ultrasound_signal(t[:1], np.zeros(1), np.zeros(1), np.arange(3.0))
    with pytest.raises(ConfigError, match="equally spaced"):
        ultrasound_signal(t, np.zeros(len(t)), np.zeros(len(t)), np.array([0.0, 0.0, 1.0]))


def _autocorrelation_period_mm(
    values: npt.NDArray[np.float64], step_mm: float, max_mm: float = 60.0
) -> float:
    x = values - values.mean()
    ac = np.correlate(x, x, "full")[len(x) - 1 :]
    lag = find_peaks(ac[: int(max_mm / step_mm)])[0]
    return float(lag[0] * step_mm)


@pytest.mark.external
def test_real_probability_stream_gives_peaks_spaced_like_the_recording(external: Path) -> None:
    session = open_session(external / "spine-us" / "Move_thread_output0.csv")
    track, pose = session.probability, session.pose
    assert isinstance(track, ScalarTrack) and pose is not None
    # the scan runs along base y (Y_tcp 0 → 0.288 m): s is the projection of the probe position on it
    along_mm = (pose.position_m[:, 1] - pose.position_m[0, 1]) * 1000.0
    t0 = pose.t_ns[0]
    s_mm = np.interp((track.t_ns - t0).astype(float), (pose.t_ns - t0).astype(float), along_mm)
    assert s_mm[-1] == pytest.approx(288.0, abs=2.0)
    grid = SpatialGrid(0.0, 1.0, 288)
    signal = ultrasound_signal_from_track(track, s_mm, grid)
    assert signal.source == "precomputed" and signal.config["track"] == "probability"
    assert signal.warnings and "outside [0, 1]" in signal.warnings[0]  # the CSV holds values up to 1.21
    assert signal.valid.mean() > 0.99
    peaks = find_peaks(np.nan_to_num(signal.values, nan=0.0), prominence=0.05)[0]
    spacing = float(np.median(np.diff(grid.positions_mm[peaks])))
    # the recording's own period: autocorrelation of the unfiltered probabilities on the grid (17–18 mm)
    period = _autocorrelation_period_mm(resample(s_mm, track.values, grid), grid.step_mm)
    assert 12 <= len(peaks) <= 18
    assert spacing == pytest.approx(period, rel=0.15)
    assert 15.0 <= spacing <= 30.0
    # the same through the fitted spine axis and the default grid
    fitted = session_ultrasound_signal(session)
    assert fitted.grid.step_mm == 1.0 and abs(fitted.grid.end_mm - 288.0) < 2.0
    peaks_fitted = find_peaks(np.nan_to_num(fitted.values, nan=0.0), prominence=0.05)[0]
    assert float(np.median(np.diff(fitted.positions_mm[peaks_fitted]))) == pytest.approx(spacing, abs=1.5)

"""The real robotic spine scan (UR3, 59 s, no labels) gives both signals on one spatial grid."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from scipy.signal import find_peaks

from spinefuse.io import Session, open_session
from spinefuse.signals.force import force_signal
from spinefuse.signals.force_config import ForceFilterConfig
from spinefuse.signals.grid import fit_spine_axis, make_grid, position_along_mm
from spinefuse.signals.ultrasound import session_ultrasound_signal

from ..conftest import EXTERNAL

FloatArray = npt.NDArray[np.float64]


@pytest.fixture(scope="module")
def scan(external: Path) -> Session:
    return open_session(EXTERNAL / "spine-us" / "Move_thread_output0.csv")


def test_force_and_ultrasound_signals_share_one_grid(scan: Session) -> None:
    session = scan
    assert session.pose is not None
    axis = fit_spine_axis(session.pose)
    grid = make_grid(position_along_mm(axis, session.pose, session.pose.t_ns))
    force = force_signal(session, grid=grid, axis=axis)
    us = session_ultrasound_signal(session, grid=grid, axis=axis)
    np.testing.assert_array_equal(force.grid.positions_mm, us.positions_mm)
    assert 280 <= grid.n <= 295  # Y_tcp runs 0 to 0.288 m along the spine
    for values, valid in ((force.values, force.valid), (us.values, us.valid)):
        assert np.mean(valid) > 0.95
        assert np.all(np.isfinite(values[valid]))
    assert np.nanmin(force.values) >= 0.0 and np.nanmax(force.values) <= 1.0
    # the authors' per-frame probability, low-passed along the spine: regular peaks. Measured here: 14 peaks,
    # median spacing 18 mm, mean 19 mm over 288 mm (the issue expected about 20-30 mm)
    peaks, _ = find_peaks(np.nan_to_num(us.values), prominence=0.05, distance=10)
    spacing = np.diff(grid.positions_mm[peaks])
    assert 15.0 <= float(np.median(spacing)) <= 30.0
    assert 10 <= len(peaks) <= 16
    assert float(np.std(spacing)) < 0.35 * float(np.mean(spacing))  # regular, not noise


def vertebral_band_figures(values: FloatArray, positions_mm: FloatArray) -> tuple[float, float, float]:
    """Over the middle 80 % of the scan: the fraction of the signal's power (mean removed, 1 mm grid) at
    wavelengths of 15-60 mm, its RMS in that band, and its robust range (5th to 95th percentile)."""
    span = positions_mm[-1] - positions_mm[0]
    middle = (positions_mm >= positions_mm[0] + 0.1 * span) & (positions_mm <= positions_mm[-1] - 0.1 * span)
    x = values[middle & np.isfinite(values)]
    x = x - x.mean()
    power = np.abs(np.fft.rfft(x)) ** 2
    freq = np.fft.rfftfreq(len(x), 1.0)
    band = (freq >= 1.0 / 60.0) & (freq <= 1.0 / 15.0)
    fraction = float(power[band].sum() / power[1:].sum())
    band_rms = float(np.sqrt(2.0 * power[band].sum()) / len(x))
    robust_range = float(np.percentile(x, 95) - np.percentile(x, 5))
    return fraction, band_rms, robust_range


@pytest.mark.parametrize("preset", ["authors-code", "paper"])
def test_normalised_force_shows_the_vertebral_oscillation(scan: Session, preset: str) -> None:
    """The contact transient of the first ~5 mm (6.7 N at rest, decaying as the probe starts) set the
    min-max scale, leaving a flat ~0.25 over the scan. Robust: the steady-contact phase's 1st-99th
    percentiles set the scale. Measured (authors-code): band power fraction 0.39 both ways; band RMS 0.031
    -> 0.120; robust range 0.16 -> 0.65 ('paper': fraction 0.73, band RMS 0.034 -> 0.158, range 0.13 ->
    0.60)."""
    robust = ForceFilterConfig.preset(preset)
    assert robust.robust
    new = force_signal(scan, config=robust)
    old = force_signal(scan, config=replace(robust, robust=False))
    positions = new.grid.positions_mm
    fraction, band_rms, robust_range = vertebral_band_figures(new.values, positions)
    old_fraction, old_band_rms, old_range = vertebral_band_figures(old.values, positions)
    assert old_range < 0.25  # the flat signal the min-max scale gave
    assert fraction >= 0.3 and robust_range >= 0.5 and band_rms >= 0.1
    assert band_rms >= 3.0 * old_band_rms
    assert fraction == pytest.approx(old_fraction, abs=0.05)  # the same shape, on a usable scale
    ran = new.config["ran"]
    assert ran["robust"] and ran["steady"]["found"] and ran["normalisation"]["method"] == "percentiles"
    assert 0.85 <= ran["steady"]["fraction"] <= 0.97  # start (~3 s) and stop transients left out
    assert old.config["ran"]["normalisation"]["method"] == "min-max"
    # the real sensor reports the force of the probe on the tissue: corrected before filtering
    assert new.convention is not None and new.convention.decision == "applied"

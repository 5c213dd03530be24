"""The real robotic spine scan (UR3, 59 s, no labels) gives both signals on one spatial grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.signal import find_peaks

from spinefuse.io import Session, open_session
from spinefuse.signals.force import force_signal
from spinefuse.signals.grid import fit_spine_axis, make_grid, position_along_mm
from spinefuse.signals.ultrasound import session_ultrasound_signal

from ..conftest import EXTERNAL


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

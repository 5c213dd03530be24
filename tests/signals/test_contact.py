"""Steady contact: the cruise phase of a scan is found from its speed and normal force."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from spinefuse.errors import ConfigError
from spinefuse.signals.contact import SteadyContactConfig, smoothed_speed_mm_s, steady_contact

FloatArray = npt.NDArray[np.float64]


def _scan(rate_hz: float = 100.0) -> tuple[npt.NDArray[np.int64], FloatArray, FloatArray]:
    """2 s in contact at rest, a 1 s ramp to 20 mm/s, 10 s cruise, a 1 s ramp down, 1 s at rest, then
    1 s lifting off (normal force falling to 0); 10 N contact."""
    t = np.arange(0.0, 16.0, 1.0 / rate_hz)
    speed = np.interp(t, [0, 2, 3, 13, 14, 16], [0, 0, 20, 20, 0, 0])
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) / rate_hz)])
    normal = np.where(t < 15.0, 10.0, 10.0 * (16.0 - t))
    return (t * 1e9).astype(np.int64), s, normal


def test_smoothed_speed() -> None:
    t, s, _ = _scan()
    speed = smoothed_speed_mm_s(t, s, 1.0)
    assert speed[int(8.0 * 100)] == pytest.approx(20.0, rel=1e-6)
    assert speed[50] == pytest.approx(0.0, abs=1e-9)
    repeated = np.repeat(s[::4], 4)[: len(s)]  # a pose logged at a quarter of the rate, samples repeated
    assert smoothed_speed_mm_s(t, repeated, 1.0)[800] == pytest.approx(20.0, rel=0.05)


def test_the_cruise_is_found_and_trimmed() -> None:
    t, s, normal = _scan()
    steady = steady_contact(t, s, normal)
    assert steady.found and steady.cruise_speed_mm_s == pytest.approx(20.0, rel=0.01)
    assert steady.median_normal_n == pytest.approx(10.0)
    assert steady.start_ns is not None and steady.stop_ns is not None
    # speed ≥ 10 mm/s from 2.5 s (smoothed: a little earlier) to 13.5 s, then 1 s of settling each side
    assert steady.start_ns * 1e-9 == pytest.approx(3.5 - 0.25, abs=0.3)
    assert steady.stop_ns * 1e-9 == pytest.approx(12.5 + 0.25, abs=0.3)
    assert steady.fraction == pytest.approx(np.mean(steady.mask))
    assert not steady.mask[t < 3e9].any() and not steady.mask[t > 13e9].any()
    assert steady.to_dict()["found"] is True


def test_a_scan_without_a_cruise_reports_none() -> None:
    t, s, normal = _scan()
    still = steady_contact(t, np.zeros_like(s), normal)
    assert not still.found and still.mask.all()
    lifted = steady_contact(t, s, np.zeros_like(normal))  # no contact force at all
    assert not lifted.found
    strict = steady_contact(t, s, normal, SteadyContactConfig(settle_s=5.0))  # nothing left once trimmed
    assert not strict.found


def test_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="speed_band"):
        SteadyContactConfig(speed_band=(1.5, 0.5))
    with pytest.raises(ConfigError):
        SteadyContactConfig(speed_window_s=0.0)

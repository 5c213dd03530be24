"""The contact effects that make simulated force as hard as real force: breathing, probe tilt, stick-slip,
an impedance controller's path spring, and a low force-loop bandwidth. Each is off by default (the paper's
set-up) and changes the force the way its physics says."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.signal import periodogram

from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.dynamics import (
    ContactModel,
    ScanProtocol,
    ScanState,
    breathing_displacement,
    simulate_scan,
)
from spinefuse.sim.families import FAMILIES, get_family
from spinefuse.sim.family_ranges import ContactRanges
from spinefuse.sim.randomise import draw_session_config, session_rng
from spinefuse.sim.session import SimulationConfig

SUBJECT = sample_subject(np.random.default_rng(5), "S5")
PROTOCOL = ScanProtocol(force_setpoint_n=14.0, speed_mm_s=7.0)


def _scan(contact: ContactModel, seed: int = 0) -> ScanState:
    return simulate_scan(SUBJECT, PROTOCOL, contact, rng=np.random.default_rng(seed))


def _cruise(state: ScanState) -> np.ndarray:
    return state.v_mm_s > 0.9 * PROTOCOL.speed_mm_s


def test_defaults_leave_the_scan_as_it_was() -> None:
    plain = _scan(ContactModel())
    off = _scan(
        replace(ContactModel(), breathing_mm=0.0, tilt_deg=0.0, stick_slip=0.0, path_stiffness_n_mm=0.0)
    )
    assert np.array_equal(plain.force_sensor_n, off.force_sensor_n)
    assert ContactRanges() == get_family("paper").contact


def test_breathing_shows_in_the_normal_force_at_the_respiratory_rate() -> None:
    slow = replace(ContactModel(), bandwidth_hz=0.5)
    calm = _scan(slow)
    breathing = _scan(replace(slow, breathing_mm=2.5, breathing_hz=0.25))
    fz_calm, fz = (-s.force_sensor_n[_cruise(s), 2] for s in (calm, breathing))
    assert np.ptp(fz) > np.ptp(fz_calm) + 1.0
    freq, power = periodogram(fz - fz_calm, fs=1000.0)
    band = (freq > 0.1) & (freq < 1.0)
    assert 0.2 <= freq[band][np.argmax(power[band])] <= 0.31  # the rate varies from breath to breath
    # a faster loop follows the breathing better: less of it reaches the force
    fast = _scan(replace(ContactModel(), bandwidth_hz=4.0, breathing_mm=2.5, breathing_hz=0.25))
    fz_fast = -fast.force_sensor_n[_cruise(fast), 2]
    assert np.std(fz_fast) < 0.5 * np.std(fz)


def test_breathing_waveform_spans_its_peak_to_peak_and_is_reproducible() -> None:
    t = np.arange(0.0, 60.0, 0.01)
    regular = breathing_displacement(t, 2.0, 0.25, None)
    assert regular.min() == pytest.approx(0.0, abs=1e-6) and regular.max() == pytest.approx(2.0, abs=1e-3)
    a = breathing_displacement(t, 2.0, 0.25, np.random.default_rng(1))
    b = breathing_displacement(t, 2.0, 0.25, np.random.default_rng(1))
    assert np.array_equal(a, b) and 1.0 < np.ptp(a) < 3.0


def test_probe_tilt_moves_the_normal_force_onto_y() -> None:
    level = _scan(ContactModel())
    tilted = _scan(replace(ContactModel(), tilt_deg=6.0))
    cruise = _cruise(level)
    shift = np.median(tilted.force_sensor_n[cruise, 1] - level.force_sensor_n[cruise, 1])
    assert shift == pytest.approx(14.0 * np.sin(np.deg2rad(6.0)), rel=0.1)


def test_stick_slip_is_a_sawtooth_against_the_motion() -> None:
    smooth = _scan(replace(ContactModel(), friction=0.3))
    sticky = _scan(replace(ContactModel(), friction=0.3, stick_slip=0.3, skin_shear_stiffness_n_mm=0.5))
    cruise = _cruise(smooth)
    excess = sticky.force_sensor_n[cruise, 1] - smooth.force_sensor_n[cruise, 1]
    assert excess.max() <= 1e-9  # against the motion (−y while moving cranially, on the probe)
    limit = 1.3 * 0.3 * 0.3 * 14.5  # static excess, its per-cycle jitter, the force near the set point
    assert -limit < excess.min() < -0.3
    slips = np.flatnonzero(np.diff(excess) > 0.2)  # the load drops at each slip
    assert len(slips) >= 5


def test_a_path_spring_leaves_a_slow_force_error_where_the_back_leaves_the_chord() -> None:
    pure = _scan(ContactModel())
    spring = _scan(replace(ContactModel(), path_stiffness_n_mm=0.5))
    cruise = _cruise(pure)
    slow = [
        np.convolve(-s.force_sensor_n[cruise, 2], np.ones(2001) / 2001, mode="valid") for s in (pure, spring)
    ]
    assert np.ptp(slow[1]) > np.ptp(slow[0]) + 0.5


def test_the_families_draw_and_record_the_new_contact_effects() -> None:
    base = SimulationConfig()
    for name in ("invivo", "phantom", "foreign-sensor"):
        fam = get_family(name)
        drawn = [draw_session_config(fam, SUBJECT, base, session_rng(seed)) for seed in range(12)]
        contacts = [d.contact for d in drawn]
        assert any(c.tilt_deg != 0.0 for c in contacts) and any(c.stick_slip > 0.0 for c in contacts)
        assert all(abs(c.tilt_deg) <= fam.contact.tilt_deg[1] for c in contacts)
        if name == "phantom":
            assert all(c.breathing_mm == 0.0 for c in contacts)  # a phantom does not breathe
        else:
            assert any(c.breathing_mm > 0.0 for c in contacts)
            assert all(0.2 <= c.breathing_hz <= 0.33 for c in contacts if c.breathing_mm > 0.0)
        for d in drawn:
            assert d.randomisation is not None
            assert d.randomisation["contact"]["breathing_mm"] == d.contact.breathing_mm
            assert d.randomisation["contact"]["path_stiffness_n_mm"] == d.contact.path_stiffness_n_mm
    assert all(f.contact.breathing_mm == (0.0, 0.0) for f in (FAMILIES["paper"],))

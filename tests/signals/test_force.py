"""The force signal: tangential component, gaps, robustness, real data (presets: test_force_config; filter
responses: test_filters)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from spinefuse.errors import SignalError
from spinefuse.io import Session, open_session
from spinefuse.io.session import WrenchTrack
from spinefuse.signals.force import ForceSignal, force_signal
from spinefuse.signals.force_config import ForceFilterConfig
from spinefuse.signals.grid import fit_spine_axis, position_along_mm
from spinefuse.signals.tangential import tangential_component
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.session import SimulationConfig, simulate_session

FloatArray = npt.NDArray[np.float64]
EXTERNAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "external"
REAL_SCAN = EXTERNAL / "spine-us" / "Move_thread_output0.csv"


# ------------------------------------------------------------------------------------ simulated sessions


@pytest.fixture(scope="module")
def sessions(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Session]:
    folder = tmp_path_factory.mktemp("force")
    subject = sample_subject(np.random.default_rng(11), "force-test", bmi=25.0, muscularity=0.3)
    out = {}
    for key, heading, yaw in (("default", 90.0, 0.0), ("rotated", 0.0, 90.0), ("heading0", 0.0, 0.0)):
        config = SimulationConfig(
            protocol=ScanProtocol(force_setpoint_n=15.0, speed_mm_s=20.0),
            frames=False,
            heading_deg=heading,
            sensor_yaw_deg=yaw,
        )
        path = folder / f"{key}.mcap"
        simulate_session(subject, path, config=config, seed=5)
        out[key] = open_session(path)
    return out


def _agree(a: ForceSignal, b: ForceSignal) -> tuple[float, float]:
    ok = a.valid & b.valid
    r = float(np.corrcoef(a.values[ok], b.values[ok])[0, 1])
    return r, float(np.sqrt(np.mean((a.values[ok] - b.values[ok]) ** 2)))


def test_tangential_sign_follows_the_simulator(sessions: dict[str, Session]) -> None:
    """Default session: sensor y is the scan direction, so the tangential force is sensor Fy, same sign."""
    session = sessions["default"]
    assert session.pose is not None and session.wrench is not None
    axis = fit_spine_axis(session.pose)
    t, values, description = tangential_component(session, axis)
    np.testing.assert_array_equal(t, session.wrench.t_ns)
    fy = session.wrench.force_n[:, 1]
    assert np.max(np.abs(values - fy)) < 0.05 * np.ptp(fy)
    assert "pose orientation" in description


@pytest.mark.parametrize("preset", ["paper", "spatial"])
def test_force_signal_is_frame_independent(sessions: dict[str, Session], preset: str) -> None:
    """Scanning along base x (heading 0) with the sensor yawed 90° about the probe axis gives the signal
    of the default session (along base y, sensor aligned), up to noise."""
    config = ForceFilterConfig.preset(preset)
    reference = force_signal(sessions["default"], config=config)
    for key in ("heading0", "rotated"):
        other = force_signal(sessions[key], grid=reference.grid, config=config)
        r, rms = _agree(reference, other)
        assert r > 0.99, key
        assert rms < 0.05, key
    rotated = force_signal(sessions["rotated"], grid=reference.grid, config=config)
    assert "sensor x" in rotated.description and "fallback" in rotated.description
    given = force_signal(sessions["rotated"], grid=reference.grid, config=config, sensor_yaw_deg=90.0)
    assert "mounting yaw given" in given.description
    assert _agree(reference, given)[0] > 0.99


def test_force_signal_output(sessions: dict[str, Session]) -> None:
    session = sessions["default"]
    assert session.labels is not None
    for name in ForceFilterConfig.PRESETS:
        signal = force_signal(session, config=ForceFilterConfig.preset(name))
        assert signal.valid.all()
        assert np.nanmin(signal.values) == 0.0 and np.nanmax(signal.values) == 1.0
        assert signal.bridged_fraction == 0.0
        assert signal.config["name"] == name
        assert signal.config["effective"]["lowpass_cutoff_hz"] > 0
        assert signal.grid.start_mm == 0.0 and signal.grid.step_mm == 1.0
        assert signal.grid.end_mm == pytest.approx(signal.axis.span_mm, abs=2.0)
    # every labelled level lies on the grid
    assert all(lvl.end_mm is not None and lvl.end_mm < signal.grid.end_mm for lvl in session.labels.levels)


def test_effective_cut_offs_are_recorded(sessions: dict[str, Session]) -> None:
    session = sessions["default"]
    paper = force_signal(session).config["effective"]
    assert paper["drift_cutoff_hz"] == 0.05 and paper["lowpass_cutoff_hz"] == 0.3
    assert paper["lowpass_cutoff_cycles_per_mm"] == pytest.approx(0.3 / 20.0, rel=0.02)  # at 20 mm/s
    literal = ForceFilterConfig(
        name="wn-of-wrench", domain="time", drift_cutoff=0.01, lowpass_cutoff=0.05, normalised=True
    )
    wrench_wn = force_signal(session, config=literal).config["effective"]
    assert wrench_wn["drift_cutoff_hz"] == pytest.approx(2.5, rel=0.01)  # 0.01 × 250 Hz
    assert wrench_wn["lowpass_cutoff_hz"] == pytest.approx(12.5, rel=0.01)
    authors = force_signal(session, config=ForceFilterConfig.preset("authors-code")).config["effective"]
    # Wn of a position grid with one point per 1/30 s of recording: step = span / (30 × duration)
    assert session.pose is not None and session.wrench is not None
    duration_s = (session.wrench.t_ns[-1] - session.wrench.t_ns[0]) * 1e-9
    ref_step = fit_spine_axis(session.pose).span_mm / round(duration_s * 30.0)
    assert authors["lowpass_cutoff_cycles_per_mm"] == pytest.approx(0.05 * 0.5 / ref_step, rel=1e-6)
    assert authors["drift_cutoff_cycles_per_mm"] == pytest.approx(0.01 * 0.5 / ref_step, rel=1e-6)


def _with_force(session: Session, force: FloatArray, keep: npt.NDArray[np.bool_] | None = None) -> Session:
    assert session.wrench is not None
    w = session.wrench
    keep = np.ones(len(w), dtype=bool) if keep is None else keep
    wrench = WrenchTrack(w.t_ns[keep], force[keep], w.torque_nm[keep], w.topic, w.frame_id)
    return replace(session, wrench=wrench)


def test_nan_bursts_are_bridged_or_masked(sessions: dict[str, Session]) -> None:
    session = sessions["default"]
    assert session.wrench is not None and session.pose is not None
    clean = force_signal(session)
    t = (session.wrench.t_ns - session.wrench.t_ns[0]) * 1e-9
    force = session.wrench.force_n.copy()
    short = ((t > 3.0) & (t < 3.3)) | ((t > 7.0) & (t < 7.2))
    long = (t > 5.0) & (t < 6.5)
    force[short | long] = np.nan
    damaged = force_signal(_with_force(session, force))
    axis = clean.axis
    s_long = position_along_mm(axis, session.pose, session.wrench.t_ns[long])
    x = damaged.grid.positions_mm
    inside_long = (x > s_long.min() + 1.0) & (x < s_long.max() - 1.0)
    assert not damaged.valid[inside_long].any()
    assert np.isnan(damaged.values[inside_long]).all() and np.isnan(damaged.raw_n[inside_long]).all()
    assert np.isfinite(damaged.values[damaged.valid]).all()
    assert np.isfinite(damaged.raw_n[damaged.valid]).all()
    assert np.min(damaged.values[damaged.valid]) >= 0.0 and np.max(damaged.values[damaged.valid]) <= 1.0
    # the short bursts are bridged (0.5 s at 20 mm/s ≈ 10 mm of a ~220 mm grid), not masked
    s_short = position_along_mm(axis, session.pose, session.wrench.t_ns[short])
    assert damaged.valid[np.isin(np.round(x), np.round(s_short))].all()
    assert damaged.bridged_fraction == pytest.approx(10.0 / damaged.grid.n, abs=0.02)
    assert np.mean(damaged.valid) == pytest.approx(1 - 30.0 / damaged.grid.n, abs=0.02)
    r, _ = _agree(clean, damaged)
    assert r > 0.9


def test_missing_samples_count_as_gaps(sessions: dict[str, Session]) -> None:
    session = sessions["default"]
    assert session.wrench is not None
    t = (session.wrench.t_ns - session.wrench.t_ns[0]) * 1e-9
    keep = ~((t > 5.0) & (t < 6.0))
    signal = force_signal(
        _with_force(session, session.wrench.force_n, keep), config=ForceFilterConfig.preset("spatial")
    )
    assert np.mean(~signal.valid) == pytest.approx(20.0 / signal.grid.n, abs=0.02)
    assert np.isfinite(signal.values[signal.valid]).all()


def test_missing_streams_raise(sessions: dict[str, Session]) -> None:
    session = sessions["default"]
    with pytest.raises(SignalError, match="no wrench"):
        force_signal(replace(session, wrench=None))
    with pytest.raises(SignalError, match="no probe pose"):
        force_signal(replace(session, pose=None))
    assert session.wrench is not None
    all_nan = np.full_like(session.wrench.force_n, np.nan)
    with pytest.raises(SignalError, match="finite force"):
        force_signal(_with_force(session, all_nan))


# ------------------------------------------------------------------------------------ real data


@pytest.mark.external
def test_real_csv_scan() -> None:
    if not REAL_SCAN.is_file():
        pytest.skip(f"real scan {REAL_SCAN} is absent")
    session = open_session(REAL_SCAN)
    assert session.pose is not None
    axis = fit_spine_axis(session.pose)
    assert abs(axis.direction @ np.array([0.0, 1.0, 0.0])) > 0.99
    for name in ("paper", "authors-code", "spatial"):
        signal = force_signal(session, config=ForceFilterConfig.preset(name), axis=axis)
        assert signal.grid.end_mm - signal.grid.start_mm == pytest.approx(288.0, abs=3.0)
        finite = np.isfinite(signal.values)
        assert finite.mean() > 0.9
        assert np.all((signal.values[finite] >= 0.0) & (signal.values[finite] <= 1.0))
        assert "sensor" in signal.description


def test_robust_signal_ignores_spikes_and_transients(sessions: dict[str, Session]) -> None:
    """A 40 N single-sample spike mid-scan and a 15 N transient over the first second of travel: the
    robust signal stays the clean one; min-max normalisation is squashed by them."""
    session = sessions["default"]
    assert session.wrench is not None
    config = ForceFilterConfig.preset("authors-code")
    clean = force_signal(session, config=config)
    force = session.wrench.force_n.copy()
    t_s = (session.wrench.t_ns - session.wrench.t_ns[0]) * 1e-9
    force[len(force) // 2, 1] += 40.0
    start = (t_s >= 1.0) & (t_s < 2.0)  # as the probe starts (after 1 s at rest): static shear letting go
    force[start, 1] += 15.0 * (2.0 - t_s[start])
    dirty = _with_force(session, force)
    robust = force_signal(dirty, config=config)
    legacy = force_signal(dirty, config=replace(config, robust=False))
    assert robust.config["ran"]["spikes_replaced"] >= 1
    steady = robust.config["ran"]["steady"]
    assert steady["found"] and steady["start_ns"] > session.wrench.t_ns[0] + 1_000_000_000
    r, rms = _agree(clean, robust)
    assert r > 0.99 and rms < 0.03
    middle = slice(clean.grid.n // 10, clean.grid.n * 9 // 10)

    def spread(values: FloatArray) -> float:
        return float(np.percentile(values[middle], 95) - np.percentile(values[middle], 5))

    assert spread(robust.values) == pytest.approx(spread(clean.values), abs=0.05)
    assert spread(legacy.values) < 0.5 * spread(robust.values)  # the spike and transient set the scale
    assert legacy.config["ran"] == {"robust": False, "steady": steady, "normalisation": {"method": "min-max"}}

"""The force figures take positions and force as the force signal does: the fitted spine axis (not the chord
from the first to the last pose) and the tangential component (not the sensor's raw Fy)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import SignalError
from spinefuse.figures.force import along_spine
from spinefuse.io import Session, open_session
from spinefuse.io.session import PoseTrack
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.session import SimulationConfig, simulate_session

LENGTH_MM = 150.0
YAW_DEG = 40.0


@pytest.fixture(scope="module")
def scans(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """One SIMULATED 150 mm scan along base +y at 15 N, recorded with the sensor mounted straight and with
    it turned 40° about the probe axis (same subject and seed: same motion, forces and noise draws)."""
    folder = tmp_path_factory.mktemp("force-figure")
    subject = sample_subject(np.random.default_rng(5), "T", bmi=24.0)
    protocol = ScanProtocol(force_setpoint_n=15.0, length_mm=LENGTH_MM)
    paths = folder / "straight.mcap", folder / "turned.mcap"
    for path, yaw in zip(paths, (0.0, YAW_DEG), strict=True):
        config = SimulationConfig(protocol=protocol, frames=False, sensor_yaw_deg=yaw)
        simulate_session(subject, path, config=config, seed=3)
    return paths


def _with_sideways_move(session: Session, lateral_mm: float = 40.0) -> Session:
    """`session` with the probe sliding `lateral_mm` sideways (base x) over 4 s after the scan."""
    pose = session.pose
    assert pose is not None
    n = 400
    t = pose.t_ns[-1] + 10_000_000 * np.arange(1, n + 1, dtype=np.int64)
    side = pose.position_m[-1] + np.outer(np.linspace(0.0, lateral_mm * 1e-3, n), [1.0, 0.0, 0.0])
    turned = np.tile(pose.orientation_xyzw[-1], (n, 1))
    moved = PoseTrack(np.r_[pose.t_ns, t], np.r_[pose.position_m, side], np.r_[pose.orientation_xyzw, turned])
    return replace(session, pose=moved)


def test_positions_are_on_the_fitted_spine_axis_not_the_chord(scans: tuple[Path, Path]) -> None:
    session = open_session(scans[0])
    s, _, _ = along_spine(session)
    assert s.min() == pytest.approx(0.0, abs=0.5) and s.max() == pytest.approx(LENGTH_MM, abs=1.0)
    moved = _with_sideways_move(session)
    s_moved, _, _ = along_spine(moved)
    assert len(s_moved) == len(s)
    assert np.max(np.abs(s_moved - s)) < 1.5  # the sideways move barely tilts the principal axis
    # ... while the chord from the first to the last pose leans towards it: 5 mm off by the scan's end
    assert moved.pose is not None and session.wrench is not None
    p = moved.pose.position_m
    chord = (p[-1] - p[0]) / np.linalg.norm(p[-1] - p[0])
    s_chord = np.interp(session.wrench.t_ns, moved.pose.t_ns, (p - p[0]) @ chord * 1e3)[: len(s)]
    assert np.max(np.abs(s_chord - s)) > 4.0


def test_force_is_the_tangential_component_with_the_declared_mounting_yaw(scans: tuple[Path, Path]) -> None:
    straight, turned = (open_session(p) for p in scans)
    s, fy, fz = along_spine(straight)
    turned.metadata.setdefault("sensor", {})["mounting_yaw_deg"] = YAW_DEG  # as a lab declares its mount
    s_turned, fy_turned, fz_turned = along_spine(turned)
    np.testing.assert_allclose(s_turned, s)
    np.testing.assert_allclose(fz_turned, fz, atol=0.3)  # the yaw is about z; only the noise draws differ
    assert np.std(fy) > 1.0  # the spinous processes show in the tangential force
    assert float(np.sqrt(np.mean((fy_turned - fy) ** 2))) < 0.1
    # the turned sensor's own y axis sees cos 40° of it and some of the lateral force
    assert turned.wrench is not None and len(turned.wrench) == len(fy)  # every sample has a position
    raw = np.asarray(turned.wrench.force_n[:, 1])
    assert float(np.sqrt(np.mean((raw - fy) ** 2))) > 0.5


def test_no_pose_is_a_signal_error(scans: tuple[Path, Path]) -> None:
    session = replace(open_session(scans[0]), pose=None)
    with pytest.raises(SignalError, match="need pose and wrench"):
        along_spine(session)

"""Safety limits, enforced by the driver on the simulated robot: force spike, silent commands, over-speed,
workspace."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spinefuse.errors import SafetyStop
from spinefuse.io import open_session
from spinefuse.robot import ForceSpike, RobotDriver, SafetyLimits, SafetyMonitor, run_capture
from spinefuse.robot.capture import move_to

SimFactory = Callable[..., Any]
ProtocolFactory = Callable[..., Any]


def test_a_force_spike_stops_the_robot_and_leaves_no_file(
    tmp_path: Path, make_sim: SimFactory, protocol_for: ProtocolFactory
) -> None:
    # the scan moves from about 3 s on; the subject pushes back with 40 N at 3.5 s
    sim = make_sim(faults=(ForceSpike(at_s=3.5, force_n=40.0, duration_s=0.1),))
    out = tmp_path / "spike.mcap"
    with pytest.raises(SafetyStop) as info:
        run_capture(sim, protocol_for(sim, length_mm=60.0), SafetyLimits(max_force_n=25.0), out)
    stop = info.value
    assert stop.reason == "force"
    assert stop.values["force_n"] > 25.0 and stop.values["limit_n"] == 25.0
    assert "exceeds the limit 25 N" in str(stop)
    t_stop_s = (stop.values["t_ns"] - sim.start_ns) / 1e9
    assert 3.5 < t_stop_s < 3.56  # caught on the rising edge of the spike, within a few milliseconds
    along_mm = (sim.state().position_m - sim.position_over(0.0)) @ sim.spine_direction * 1e3
    assert 5.0 < along_mm < 60.0  # it struck in the middle of the scan
    assert sim.stop_count >= 1
    sim.wait(0.3)  # the robot decelerates within its servo lag and stays put
    before = sim.state().position_m
    sim.wait(0.5)
    np.testing.assert_allclose(sim.state().velocity_m_s, 0.0, atol=1e-9)
    np.testing.assert_allclose(sim.state().position_m, before, atol=2e-4)  # pose noise only
    assert list(tmp_path.iterdir()) == []  # nothing written, not even the partial file


def test_a_stop_is_latched(make_sim: SimFactory) -> None:
    sim = make_sim()
    driver = RobotDriver(sim, SafetyLimits(max_force_n=25.0))
    sim.inject_force_spike(60.0, duration_s=0.05)
    with pytest.raises(SafetyStop, match="force"):
        driver.wait(0.1)
    with pytest.raises(SafetyStop) as info:
        driver.command_twist([0.0, 0.01, 0.0])
    assert info.value.reason == "latched"
    driver.monitor.reset()
    driver.command_twist([0.0, 0.0, 0.0])


def test_a_silent_command_stream_trips_the_watchdog(make_sim: SimFactory) -> None:
    sim = make_sim()
    driver = RobotDriver(sim, SafetyLimits(watchdog_s=0.1))
    driver.command_twist([0.0, 0.01, 0.0])
    driver.wait(0.05)  # within the watchdog: fine
    assert np.linalg.norm(sim.state().velocity_m_s) > 0.005
    with pytest.raises(SafetyStop) as info:
        driver.wait(1.0)  # the controller falls silent
    assert info.value.reason == "watchdog"
    assert 0.1 < info.value.values["silent_s"] <= 0.13
    assert sim.stop_count == 1
    sim.wait(0.3)
    np.testing.assert_allclose(sim.state().velocity_m_s, 0.0, atol=1e-9)


def test_a_stopped_robot_needs_no_commands(make_sim: SimFactory) -> None:
    sim = make_sim()
    driver = RobotDriver(sim, SafetyLimits(watchdog_s=0.1))
    driver.command_twist([0.0, 0.01, 0.0])
    driver.stop()
    driver.wait(0.5)  # no motion commanded: the watchdog is not armed


def test_over_speed_is_clamped_to_the_cap(
    tmp_path: Path, make_sim: SimFactory, protocol_for: ProtocolFactory, caplog: pytest.LogCaptureFixture
) -> None:
    sim = make_sim()
    protocol = protocol_for(sim, length_mm=60.0, speed_mm_s=40.0)
    with caplog.at_level(logging.WARNING, logger="spinefuse"):
        path = run_capture(sim, protocol, SafetyLimits(max_speed_mm_s=20.0), tmp_path / "fast.mcap")
    assert "clamped to the caps 20.0 mm/s" in caplog.text
    session = open_session(path)
    assert session.pose is not None
    along_mm = (session.pose.position_m - session.pose.position_m[0]) @ protocol.direction * 1e3
    t_s = (session.pose.t_ns - session.pose.t_ns[0]) / 1e9
    cruise = (along_mm > 10.0) & (along_mm < 50.0)
    measured = float(np.polyfit(t_s[cruise], along_mm[cruise], 1)[0])
    assert 19.0 < measured <= 20.05
    assert session.metadata["speed_mm_s"] == 20.0  # what the driver let through
    measured_meta = session.metadata["extra"]["measured"]
    assert measured_meta["clamped_commands"] > 0
    assert measured_meta["cruise_speed_mm_s"] == pytest.approx(measured, abs=0.3)


def test_a_target_outside_the_workspace_is_refused(
    tmp_path: Path, make_sim: SimFactory, protocol_for: ProtocolFactory
) -> None:
    sim = make_sim()
    protocol = protocol_for(sim, length_mm=200.0)  # ends at base y = +0.10 m
    limits = SafetyLimits(workspace_max_m=(0.9, 0.05, 0.8))
    start = sim.state().position_m
    with pytest.raises(SafetyStop) as info:
        run_capture(sim, protocol, limits, tmp_path / "out.mcap")
    assert info.value.reason == "workspace"
    assert "scan end (0.550, 0.100, 0.260) m is outside the workspace box" in str(info.value)
    sim.wait(0.2)
    np.testing.assert_allclose(sim.state().position_m, start, atol=2e-4)  # it never moved
    assert list(tmp_path.iterdir()) == []
    driver = RobotDriver(sim, limits)
    with pytest.raises(SafetyStop, match="refused"):
        move_to(driver, [0.55, 0.2, 0.3], 10.0, protocol)
    assert driver.monitor.tripped is None  # a refusal is not a stop


def test_the_monitor_leaving_the_workspace_is_a_hard_stop() -> None:
    monitor = SafetyMonitor(SafetyLimits())
    monitor.check_position([0.5, 0.0, 0.3], 0)
    with pytest.raises(SafetyStop, match="left the workspace box"):
        monitor.check_position([0.5, 0.0, -0.01], 1)
    assert monitor.tripped is not None and monitor.tripped.reason == "workspace"


def test_the_monitor_clamps_angular_speed_and_keeps_direction() -> None:
    monitor = SafetyMonitor(SafetyLimits(max_speed_mm_s=10.0, max_angular_speed_deg_s=10.0))
    v, w = monitor.filter_twist([0.0, 0.03, 0.04], [0.0, 0.0, 1.0], 0)
    np.testing.assert_allclose(v, [0.0, 0.006, 0.008])
    np.testing.assert_allclose(w, [0.0, 0.0, np.radians(10.0)])
    with pytest.raises(SafetyStop, match="non-finite"):
        monitor.filter_twist([np.nan, 0.0, 0.0], [0.0, 0.0, 0.0], 1)

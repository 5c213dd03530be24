"""One protocol for the simulator and the capture driver: the same scan and sweep parameters, the BMI rule."""

from __future__ import annotations

import inspect

import pytest

from spinefuse.protocol import is_optimal, optimal_setpoint_n
from spinefuse.robot import CaptureProtocol
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.sweep import SWEEP_PROTOCOL, simulate_sweep

START = (0.55, -0.10, 0.26)


def test_the_capture_driver_scans_and_sweeps_as_the_simulator_does() -> None:
    robot, sim = CaptureProtocol(START), ScanProtocol()
    scan = (robot.speed_mm_s, robot.force_setpoint_n, robot.accel_mm_s2, robot.settle_s, robot.hold_end_s)
    assert scan == (sim.speed_mm_s, sim.force_setpoint_n, sim.accel_mm_s2, sim.settle_s, sim.hold_end_s)
    assert scan == (20.0, 10.0, 80.0, 1.0, 0.5)
    sweep = (robot.sweep_speed_mm_s, robot.sweep_setpoint_n, robot.sweep_accel_mm_s2)
    assert sweep == (SWEEP_PROTOCOL.speed_mm_s, SWEEP_PROTOCOL.force_setpoint_n, SWEEP_PROTOCOL.accel_mm_s2)
    assert sweep == (5.0, 2.0, 20.0)
    half_width = inspect.signature(simulate_sweep).parameters["half_width_mm"].default
    assert robot.sweep_half_width_mm == half_width == 35.0


@pytest.mark.parametrize(("bmi", "setpoint_n"), [(18.0, 10.0), (22.99, 10.0), (23.0, 15.0), (31.0, 15.0)])
def test_one_set_point_rule_for_the_simulator_and_the_robot(bmi: float, setpoint_n: float) -> None:
    assert optimal_setpoint_n(bmi) == setpoint_n
    assert CaptureProtocol.for_bmi(bmi, START).force_setpoint_n == setpoint_n
    assert is_optimal(bmi, setpoint_n, 20.0) and not is_optimal(bmi, 25.0 - setpoint_n, 20.0)
    assert not is_optimal(bmi, setpoint_n, 12.0) and not is_optimal(None, setpoint_n, 20.0)

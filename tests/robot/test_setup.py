"""`robot.setup`: the choices of a capture and the defaults each backend fills in (what `spinefuse capture`
used to decide itself)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.robot.setup import (
    REAL_DIRECTION,
    REAL_LENGTH_MM,
    CaptureSetup,
    open_capture_backend,
    setup_protocol,
)
from spinefuse.robot.sim_backend import SimBackend


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"backend": "kuka"}, "unknown backend 'kuka' (one of: sim, ros2)"),
        ({"target": "T12"}, "--target must be one of L5, L4, L3, L2, L1, not 'T12'"),
        ({"backend": "ros2"}, "give --bmi (the set point follows from it) or --setpoint"),
        ({"bmi": 80.0}, "--bmi 80 is outside the simulator's range 15-45 kg/m²"),
        ({"bmi": 14.5}, "--bmi 14.5 is outside the simulator's range 15-45 kg/m²"),
    ],
)
def test_bad_choices_are_config_errors(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as caught:
        CaptureSetup(**kwargs)  # type: ignore[arg-type]
    assert str(caught.value) == message


def test_a_real_robot_may_have_any_plausible_bmi_and_the_target_is_normalised() -> None:
    assert CaptureSetup(backend="ros2", bmi=50.0).bmi == 50.0  # the simulator's range is not a robot's
    assert CaptureSetup(target="l3").target == "L3"


def test_sim_defaults_come_from_the_simulated_subject() -> None:
    setup = CaptureSetup(bmi=24.0, frame_size=(64, 48), seed=2)
    robot, sim = open_capture_backend(setup)
    try:
        assert isinstance(sim, SimBackend) and robot is sim and sim.subject.bmi == 24.0
        protocol = setup_protocol(setup, sim)
        assert protocol.force_setpoint_n == 15.0 and protocol.speed_mm_s == 20.0
        assert np.allclose(protocol.start_position_m, sim.position_over(0.0))
        assert np.allclose(protocol.scan_direction, sim.spine_direction)
        assert protocol.length_mm == round(sim.scan_length_mm)
    finally:
        robot.close()


def test_sim_draws_the_bmi_when_none_is_given_and_the_rule_picks_the_set_point() -> None:
    setup = CaptureSetup(frame_size=(64, 48), seed=3, length_mm=40.0)
    robot, sim = open_capture_backend(setup)
    try:
        assert sim is not None
        protocol = setup_protocol(setup, sim)
        assert protocol.bmi == sim.subject.bmi and protocol.length_mm == 40.0
        assert protocol.force_setpoint_n == (10.0 if sim.subject.bmi < 23.0 else 15.0)
    finally:
        robot.close()


def test_real_robot_defaults_and_what_it_needs() -> None:
    start = (0.5, 0.0, 0.3)
    at_23 = setup_protocol(CaptureSetup(backend="ros2", bmi=23.0, start_m=start))
    assert at_23.force_setpoint_n == 15.0  # the paper's rule: 15 N from BMI 23
    assert at_23.scan_direction == REAL_DIRECTION and at_23.length_mm == REAL_LENGTH_MM == 200.0
    below = setup_protocol(CaptureSetup(backend="ros2", bmi=22.9, start_m=start, length_mm=120.0))
    assert below.force_setpoint_n == 10.0 and below.length_mm == 120.0
    given = setup_protocol(CaptureSetup(backend="ros2", setpoint_n=7.5, start_m=start, direction=(1, 0, 0)))
    assert given.force_setpoint_n == 7.5 and given.bmi is None and given.scan_direction == (1, 0, 0)
    with pytest.raises(ConfigError, match=r"^--start x,y,z is needed with a real robot"):
        setup_protocol(CaptureSetup(backend="ros2", bmi=24.0))


def test_default_output_paths_sit_beside_the_scan(tmp_path: Path) -> None:
    from spinefuse.analyze import default_report_dir
    from spinefuse.robot.setup import default_sweep_path

    scan = tmp_path / "day1" / "scan.mcap"
    assert default_sweep_path(scan, "L3") == tmp_path / "day1" / "scan-sweep-L3.mcap"
    assert default_report_dir(scan) == tmp_path / "day1" / "scan-report"
    assert default_report_dir(tmp_path / "bag_folder") == tmp_path / "bag_folder-report"
    assert default_report_dir(tmp_path / "sweep.v2.mha") == tmp_path / "sweep.v2-report"

"""The capture protocol: the paper's BMI rule, defaults from the simulator, clear validation errors."""

from __future__ import annotations

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.robot import CaptureProtocol, SafetyLimits

START = (0.55, -0.10, 0.26)


def test_the_bmi_rule_picks_the_set_point() -> None:
    assert CaptureProtocol.for_bmi(23.0, START).force_setpoint_n == 15.0
    assert CaptureProtocol.for_bmi(22.9, START).force_setpoint_n == 10.0
    assert CaptureProtocol.for_bmi(30.0, START).force_setpoint_n == 15.0
    paper = CaptureProtocol.for_bmi(24.0, START)
    assert (paper.name, paper.speed_mm_s, paper.bmi, paper.paramedian_rotation_deg) == (
        "paper",
        20.0,
        24.0,
        90.0,
    )
    custom = CaptureProtocol.for_bmi(24.0, START, force_setpoint_n=2.0)
    assert (custom.force_setpoint_n, custom.name) == (2.0, "custom")


def test_geometry_of_the_scan_line() -> None:
    p = CaptureProtocol(START, scan_direction=(1.0, 0.0, 0.0), length_mm=100.0)
    np.testing.assert_allclose(p.end_position_m, [0.65, -0.10, 0.26])
    np.testing.assert_allclose(p.position_along(25.0), [0.575, -0.10, 0.26])
    assert p.describe()["scan_direction"] == [1.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"scan_direction": (1.0, 1.0, 0.0)}, "scan_direction must be a unit vector"),
        ({"scan_direction": (0.0, 0.0, 1.0)}, "is not horizontal"),
        ({"speed_mm_s": 0.0}, "speed_mm_s must be a positive number"),
        ({"force_setpoint_n": -1.0}, "force_setpoint_n must be a positive number"),
        ({"length_mm": float("nan")}, "length_mm must be a positive number"),
        ({"contact_threshold_n": 12.0}, "contact_threshold_n (12 N) must be below the set points"),
        ({"paramedian_rotation_deg": 270.0}, "paramedian_rotation_deg must lie in [-180, 180]"),
        ({"start_position_m": (0.5, 0.1)}, "start_position_m must be three finite numbers"),
    ],
)
def test_bad_protocols_are_config_errors(kwargs: dict[str, object], message: str) -> None:
    args: dict[str, object] = {"start_position_m": START} | kwargs
    with pytest.raises(ConfigError) as info:
        CaptureProtocol(**args)
    assert message in str(info.value)


def test_for_bmi_rejects_unknown_fields_and_bmis() -> None:
    with pytest.raises(ConfigError, match="unknown capture protocol field"):
        CaptureProtocol.for_bmi(24.0, START, sped_mm_s=10.0)
    with pytest.raises(ConfigError, match=r"bmi must lie in 10\.\.60"):
        CaptureProtocol.for_bmi(80.0, START)


def test_bad_limits_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="max_force_n must be a positive number"):
        SafetyLimits(max_force_n=0.0)
    with pytest.raises(ConfigError, match="must be below max"):
        SafetyLimits(workspace_min_m=(0.0, 0.0, 0.5), workspace_max_m=(1.0, 1.0, 0.5))

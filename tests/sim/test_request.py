"""`sim.request`: one simulated session as `spinefuse simulate session` asks for it."""

from __future__ import annotations

from pathlib import Path

import pytest

from spinefuse.errors import ConfigError, InputError, SpinefuseError
from spinefuse.io import open_session
from spinefuse.sim.anatomy import BMI_RANGE_KG_M2, check_bmi
from spinefuse.sim.families import get_family
from spinefuse.sim.request import SessionRequest, simulate_requested_session


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"sex": "other"}, "sex must be 'female' or 'male', not 'other'"),
        ({"speed_mm_s": 0.0}, "--speed and --setpoint must be positive (mm/s, N)"),
        ({"setpoint_n": -1.0}, "--speed and --setpoint must be positive (mm/s, N)"),
        ({"bmi": 80.0}, "--bmi 80 is outside the simulator's range 15-45 kg/m²"),
        ({"muscularity": 3.0}, "--muscularity must lie in [0, 1], not 3"),
    ],
)
def test_bad_requests_are_config_errors(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as caught:
        SessionRequest(**kwargs)  # type: ignore[arg-type]
    assert str(caught.value) == message


def test_bmi_range_bounds_are_inclusive() -> None:
    low, high = BMI_RANGE_KG_M2
    assert check_bmi(low) == low and check_bmi(high) == high
    with pytest.raises(ConfigError, match=r"^BMI 45\.5 is outside the simulator's range 15-45 kg/m²$"):
        check_bmi(45.5)


def test_an_unknown_family_or_corruption_preset_is_refused_before_writing(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    with pytest.raises(InputError, match=r"^unknown randomisation family 'nope' \(one of paper, ") as fam:
        simulate_requested_session(out, SessionRequest(family="nope"))
    assert isinstance(fam.value, SpinefuseError) and isinstance(fam.value, ValueError)
    with pytest.raises(ConfigError, match=r"^unknown corruption preset 'lots'"):
        simulate_requested_session(out, SessionRequest(corruptions="lots"))
    assert not out.exists()
    assert get_family("paper").draws_nothing


@pytest.mark.parametrize(("bmi", "setpoint_n"), [(22.9, 10.0), (23.0, 15.0)])
def test_the_set_point_follows_the_papers_rule(tmp_path: Path, bmi: float, setpoint_n: float) -> None:
    out = tmp_path / "s.mcap"
    request = SessionRequest(bmi=bmi, frame_size=(32, 24), seed=1, subject_id="SIM-07")
    result, family, force = simulate_requested_session(out, request)
    assert force == setpoint_n and family.name == "paper"
    assert result.subject.bmi == bmi and result.subject.subject_id == "SIM-07"
    meta = open_session(out).metadata
    assert meta["force_setpoint_n"] == setpoint_n and meta["speed_mm_s"] == 20.0

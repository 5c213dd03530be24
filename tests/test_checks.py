"""`spinefuse.checks`: one message style for bad option values."""

from __future__ import annotations

import pytest

from spinefuse.checks import check_at_least, check_option, check_options, check_range, parse_frame_size
from spinefuse.errors import ConfigError


def test_check_option_returns_the_allowed_value_or_names_the_choices() -> None:
    assert check_option("mode", "b", ("a", "b")) == "b"
    assert check_options("mode", ["b", "a", "b"], ("a", "b")) == ["b", "a", "b"]
    with pytest.raises(ConfigError, match=r"^unknown mode 'c' \(one of a, b\)$"):
        check_options("mode", ["a", "c"], ("a", "b"))
    with pytest.raises(ConfigError, match=r"^unknown level 0 \(one of 1, 2\)$"):
        check_option("level", 0, (1, 2))


def test_check_range_bounds_are_inclusive() -> None:
    assert check_range("--bmi", 15.0, 15.0, 45.0) == 15.0 and check_range("--bmi", 45, 15.0, 45.0) == 45
    with pytest.raises(ConfigError, match=r"^--bmi 80 is outside 15-45 kg/m²$"):
        check_range("--bmi", 80.0, 15.0, 45.0, unit="kg/m²")
    with pytest.raises(ConfigError, match="nan is outside"):
        check_range("--bmi", float("nan"), 15.0, 45.0)
    with pytest.raises(ConfigError, match=r"2\.5 is outside"):
        check_range("n", 2.5, 1, 5, integer=True)


def test_check_range_can_name_the_range() -> None:
    with pytest.raises(ConfigError, match=r"^--bmi 80 is outside the simulator's range 15-45 kg/m²$"):
        check_range("--bmi", 80, 15.0, 45.0, unit="kg/m²", range_name="the simulator's range")


def test_check_at_least_includes_the_bound() -> None:
    assert check_at_least("--epochs", 1, 1) == 1 and check_at_least("--stride", 7, 1) == 7
    with pytest.raises(ConfigError, match=r"^--epochs must be at least 1$"):
        check_at_least("--epochs", 0, 1)
    with pytest.raises(ConfigError, match=r"^--seeds must be at least 2$"):
        check_at_least("--seeds", -3, 2)


def test_parse_frame_size_reads_width_by_height_within_bounds() -> None:
    assert parse_frame_size("800x600") == (800, 600)
    assert parse_frame_size("16X4096") == (16, 4096)
    with pytest.raises(ConfigError, match=r"^frame size must look like 800x600, not 'big'$"):
        parse_frame_size("big")
    with pytest.raises(ConfigError, match=r"^frame size 15x600 is outside 16\.\.4096 px$"):
        parse_frame_size("15x600")
    with pytest.raises(ConfigError, match=r"outside 32\.\.64 px"):
        parse_frame_size("65x40", low=32, high=64)

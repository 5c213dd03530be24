"""`spinefuse capture`: a simulated capture that validates; bad options are one `Error:` line."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from spinefuse.io import open_session
from spinefuse_cli.main import app

runner = CliRunner()


def test_capture_with_the_sim_backend_writes_a_valid_session(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    args = ["--backend", "sim", "--bmi", "24", "--out", str(out), "--frame-size", "64x48", "--length", "40"]
    result = runner.invoke(app, ["capture", *args, "--seed", "2"])
    assert result.exit_code == 0, result.output
    assert "SIMULATED capture of subject SIM-01 (BMI 24), 15 N, 20 mm/s" in " ".join(result.stdout.split())
    assert runner.invoke(app, ["validate", str(out)]).exit_code == 0
    session = open_session(out)
    assert session.metadata["force_setpoint_n"] == 15.0 and session.metadata["simulated"] is True
    assert session.frames is not None and session.frames.shape == (48, 64)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--backend", "kuka"], "Error: unknown backend 'kuka' (one of: sim, ros2)"),
        (["--bmi", "24", "--speed", "-5"], "Error: speed_mm_s must be a positive number, not -5.0"),
        (["--bmi", "24", "--frame-size", "big"], "Error: frame size must look like 800x600, not 'big'"),
        (
            ["--bmi", "24", "--direction", "1,1"],
            "Error: --direction must be three comma-separated numbers x,y,z, not '1,1'",
        ),
        (["--backend", "ros2", "--setpoint", "10", "--start", "0.5,0,0.3"], None),
    ],
)
def test_bad_options_are_one_error_line(tmp_path: Path, args: list[str], message: str | None) -> None:
    out = tmp_path / "x.mcap"
    result = runner.invoke(app, ["capture", "--out", str(out), *args])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ")
    if message is None:  # ROS 2 is not installed here
        assert "rclpy" in lines[0]
    else:
        assert lines[0] == message
    assert "Traceback" not in result.output
    assert list(tmp_path.iterdir()) == []


def test_capture_target_stops_over_the_level_found_online(tmp_path: Path) -> None:
    from spinefuse.models import SHIPPED_BUNDLE

    out = tmp_path / "t.mcap"
    args = ["--backend", "sim", "--seed", "1", "--frame-size", "128x96", "--out", str(out)]
    result = runner.invoke(app, ["capture", *args, "--target", "l4", "--models", str(SHIPPED_BUNDLE)])
    assert result.exit_code == 0, result.output
    text = " ".join(result.stdout.split())
    assert "L4 committed online by Fusion" in text and "SIMULATED truth" in text
    error = float(text.split(" mm from its labelled centre")[0].rsplit("(", 1)[1])
    assert abs(error) < 5.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t-report", "t-sweep-L4.mcap", "t.mcap"]
    online = open_session(out).metadata["extra"]["online"]
    assert online["outcome"] == "found" and [c["level"] for c in online["committed"]] == ["L5", "L4"]


def test_capture_target_the_scan_does_not_reach_is_one_error_line(tmp_path: Path) -> None:
    from spinefuse.models import SHIPPED_BUNDLE

    out = tmp_path / "t.mcap"
    args = ["--backend", "sim", "--seed", "1", "--frame-size", "128x96", "--length", "80", "--out", str(out)]
    result = runner.invoke(app, ["capture", *args, "--target", "L1", "--models", str(SHIPPED_BUNDLE)])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "L1 was not committed by the end of the scan" in lines[0], lines
    assert "no sweep was recorded" in lines[0] and "Traceback" not in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.mcap"]  # the scan is kept
    assert open_session(out).metadata["extra"]["online"]["outcome"] == "not reached"

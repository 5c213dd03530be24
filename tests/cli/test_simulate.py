"""`spinefuse simulate`: files that validate, clear errors for bad options."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from spinefuse.io import open_session
from spinefuse.protocol import optimal_setpoint_n
from spinefuse_cli.main import app

runner = CliRunner()


def test_simulate_session_writes_a_valid_labelled_recording(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    result = runner.invoke(
        app, ["simulate", "session", "--out", str(out), "--bmi", "25", "--frame-size", "40x30", "--seed", "3"]
    )
    assert result.exit_code == 0, result.output
    assert "SIMULATED subject SIM-01 (BMI 25.0" in result.stdout
    assert "15 N" in result.stdout  # the paper's rule: BMI above 23 → 15 N
    session = open_session(out)
    assert session.metadata["force_setpoint_n"] == 15.0 and session.metadata["simulated"] is True
    assert session.frames is not None and session.frames.shape == (30, 40)
    assert session.labels is not None and len(session.labels.levels) == 5
    assert runner.invoke(app, ["validate", str(out)]).exit_code == 0


@pytest.mark.parametrize("bmi", [22.9, 23.0, 23.1])
def test_simulate_session_default_setpoint_follows_the_library_rule(tmp_path: Path, bmi: float) -> None:
    out = tmp_path / "s.mcap"
    args = ["simulate", "session", "--out", str(out), "--bmi", str(bmi), "--frame-size", "40x30"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    session = open_session(out)
    assert session.metadata["force_setpoint_n"] == optimal_setpoint_n(session.metadata["bmi"])
    assert session.metadata["force_setpoint_n"] == (10.0 if bmi < 23.0 else 15.0)


def test_simulate_cohort_writes_a_manifest(tmp_path: Path) -> None:
    result = runner.invoke(
        app,
        [
            "simulate",
            "cohort",
            "--preset",
            "paper",
            "--out",
            str(tmp_path),
            "--subjects",
            "1",
            "--datasets",
            "1",
            "--frame-size",
            "32x24",
        ],
    )
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "cohort.manifest.json").read_text())
    assert [s["path"] for s in manifest["sessions"]] == ["dataset1/D1-S01/scan-2N-20mms.mcap"]


def test_simulate_session_with_a_family_records_its_draw(tmp_path: Path) -> None:
    out = tmp_path / "f.mcap"
    args = ["simulate", "session", "--out", str(out), "--frame-size", "40x30", "--seed", "2"]
    result = runner.invoke(app, [*args, "--family", "foreign-sensor"])
    assert result.exit_code == 0, result.output
    assert "family foreign-sensor" in result.stdout
    drawn = open_session(out).metadata["extra"]["randomisation"]
    assert drawn["family"] == "foreign-sensor" and drawn["contact"]["reports"] == "on_tissue"
    bad = runner.invoke(app, [*args, "--family", "nope"])
    assert bad.exit_code != 0 and "unknown randomisation family 'nope'" in bad.output


def test_bad_options_are_one_line_errors(tmp_path: Path) -> None:
    cases = [
        (
            ["simulate", "session", "--out", str(tmp_path / "a.mcap"), "--frame-size", "big"],
            "Error: frame size must look like 800x600, not 'big'",
        ),
        (
            ["simulate", "session", "--out", str(tmp_path / "a.mcap"), "--corruptions", "lots"],
            "Error: unknown corruption preset 'lots' (one of none, paper)",
        ),
        (
            ["simulate", "cohort", "--out", str(tmp_path), "--preset", "mine"],
            "Error: unknown cohort preset 'mine' (one of paper)",
        ),
        (
            ["simulate", "cohort", "--out", str(tmp_path), "--datasets", "4", "--subjects", "1"],
            "Error: dataset 4 is not one of the paper's datasets 1, 2, 3",
        ),
    ]
    for args, message in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 1, args
        assert result.stderr.strip() == message
    assert not (tmp_path / "a.mcap").exists()


def test_out_of_range_protocols_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "a.mcap"
    for args, message in (
        (["--speed", "0"], "Error: --speed and --setpoint must be positive (mm/s, N)"),
        (["--muscularity", "3"], "Error: --muscularity must lie in [0, 1], not 3"),
        (["--bmi", "80"], "Error: --bmi 80 is outside the simulator's range 15-45 kg/m²"),
    ):
        result = runner.invoke(app, ["simulate", "session", "--out", str(out), *args])
        assert result.exit_code == 1 and result.stderr.strip() == message
    assert not out.exists()

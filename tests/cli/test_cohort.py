"""`spinefuse cohort run|report`: counts, broken sessions as Error lines naming their file, exit codes."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from spinefuse.io.manifest import read_manifest
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse_cli.main import app

runner = CliRunner()
FAST = ["--threads", "1", "--no-reliance"]


def _run(manifest: Path, models: Path, out: Path) -> list[str]:
    """The arguments of `spinefuse cohort run MANIFEST --models MODELS --out OUT`."""
    return ["cohort", "run", str(manifest), "--models", str(models), "--out", str(out)]


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec = CohortSpec(datasets=(2,), subjects={2: 3}, setpoints_n=(10.0,), speeds_mm_s=(20.0,))
    return simulate_cohort(tmp_path_factory.mktemp("cli-cohort"), spec=spec, frame_size=(40, 30), seed=0)


@pytest.fixture(scope="module")
def test_split_run(cohort: Path, tiny_bundle: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`cohort run` of the test split (one session); its output folder."""
    out = tmp_path_factory.mktemp("cli-out") / "out"
    result = runner.invoke(app, [*_run(cohort, tiny_bundle, out), "--split", "d2-test", *FAST])
    assert result.exit_code == 0, result.output
    assert "1 sessions: 1 computed, 0 cached, 0 failed" in result.stdout
    assert "SIMULATED" in result.stdout
    assert (out / "report" / "report.html").is_file()
    return out


def _copy(cohort: Path, out: Path, tmp_path: Path) -> tuple[Path, Path]:
    shutil.copytree(cohort.parent, tmp_path / "cohort")
    shutil.copytree(out, tmp_path / "out")
    return tmp_path / "cohort" / cohort.name, tmp_path / "out"


def test_a_rerun_is_all_cached_and_the_report_command_tabulates(
    cohort: Path, tiny_bundle: Path, test_split_run: Path, tmp_path: Path
) -> None:
    manifest, out = _copy(cohort, test_split_run, tmp_path)
    result = runner.invoke(
        app, [*_run(manifest, tiny_bundle, out), "--split", "d2-test", *FAST, "--no-report"]
    )
    assert result.exit_code == 0, result.output
    assert "1 sessions: 0 computed, 1 cached, 0 failed" in result.stdout
    report = runner.invoke(app, ["cohort", "report", str(out)])
    assert report.exit_code == 0, report.output
    assert "SIMULATED" in report.stdout and "Levels by BMI group" in report.stdout
    assert "report.html" in report.stdout


def test_broken_sessions_are_error_lines_and_the_run_still_succeeds(
    cohort: Path, tiny_bundle: Path, test_split_run: Path, tmp_path: Path
) -> None:
    manifest, out = _copy(cohort, test_split_run, tmp_path)
    parsed = read_manifest(manifest)
    test_subject = parsed.splits["d2-test"][0]
    broken = [s for s in parsed.sessions if s.subject_id != test_subject]
    for s in broken:
        s.path.write_bytes(b"garbage" * 50)  # the only good session is the cached one
    result = runner.invoke(app, [*_run(manifest, tiny_bundle, out), *FAST])
    assert result.exit_code == 0, result.output
    assert "3 sessions: 0 computed, 1 cached, 2 failed" in result.stdout
    errors = [line for line in result.stderr.splitlines() if line.startswith("Error: ")]
    assert len(errors) == 2
    for s, line in zip(broken, errors, strict=True):
        assert str(s.path) in line
    failures = (out / "report" / "failures.csv").read_text()
    assert all(s.session_id in failures for s in broken)


def test_all_sessions_failing_exits_non_zero(cohort: Path, tiny_bundle: Path, tmp_path: Path) -> None:
    shutil.copytree(cohort.parent, tmp_path / "cohort")
    manifest = tmp_path / "cohort" / cohort.name
    for s in read_manifest(manifest).sessions:
        s.path.unlink()
    out = tmp_path / "out"
    result = runner.invoke(app, _run(manifest, tiny_bundle, out))
    assert result.exit_code == 1, result.output
    assert "0 computed, 0 cached, 3 failed" in result.stdout
    assert result.stderr.count(".mcap: no such file or folder") == 3
    assert "Error: no session could be analysed" in result.stderr
    assert not (out / "report").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--split", "nope"], "no split named 'nope'"),
        (["--dataset", "9"], "no session to analyse (dataset 9)"),
        (["--workers", "2", "--scheduler", "tcp://localhost:8786"], "not both"),
        (["--stride", "0"], "--stride must be at least 1"),
    ],
)
def test_bad_options_are_one_line_errors(
    cohort: Path, tiny_bundle: Path, tmp_path: Path, extra: list[str], message: str
) -> None:
    result = runner.invoke(app, [*_run(cohort, tiny_bundle, tmp_path / "o"), *extra])
    assert result.exit_code == 1, result.output
    assert result.stderr.startswith("Error: ") and message in result.stderr


def test_missing_inputs_are_errors(tiny_bundle: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, _run(tmp_path / "none.json", tiny_bundle, tmp_path))
    assert result.exit_code == 1 and "Error: " in result.stderr and "none.json" in result.stderr
    report = runner.invoke(app, ["cohort", "report", str(tmp_path)])
    assert report.exit_code == 1 and "no cohort run here" in report.stderr

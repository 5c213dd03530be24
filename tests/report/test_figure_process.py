"""levels.png from the helper process: the same bytes as drawn in this process, the helper really used,
this process's drawing whenever the helper fails, nothing left running; the helper's module imports
nothing else of the report."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import spinefuse.report as report
from spinefuse.report import figure_png
from spinefuse.report import figure_process as fp
from spinefuse.report.figure_process import PNG_SIGNATURE, FigureProcess
from spinefuse.results import Analysis


def _refuse(analysis: Analysis, dpi: int = 0) -> bytes:
    raise AssertionError("drawn in this process although the helper was there")


def test_the_helper_draws_the_same_png(analysis: Analysis, monkeypatch: pytest.MonkeyPatch) -> None:
    expected = figure_png(analysis)
    assert expected.startswith(PNG_SIGNATURE)
    monkeypatch.setattr("spinefuse.report.figure.figure_png", _refuse)
    with FigureProcess() as helper:
        assert helper.png(analysis) == expected


@pytest.mark.parametrize(
    "command",
    [
        [sys.executable, "-c", "import sys; sys.exit(3)"],
        [sys.executable, "-c", "import sys; sys.stdout.write('not a png')"],
        [sys.executable, "-c", "import time; time.sleep(30)"],  # past the timeout
        ["/nonexistent/python"],  # cannot start
    ],
)
def test_a_failing_helper_leaves_the_figure_to_this_process(analysis: Analysis, command: list[str]) -> None:
    with FigureProcess(timeout_s=2.0, command=command) as helper:
        proc = helper._proc
        assert helper.png(analysis) == figure_png(analysis)
    assert proc is None or proc.poll() is not None


def test_one_core_draws_here_and_close_ends_an_unused_helper(monkeypatch: pytest.MonkeyPatch) -> None:
    with FigureProcess() as helper:
        proc = helper._proc
        assert proc is not None and proc.poll() is None
    assert proc.poll() is not None and helper._proc is None  # killed, not left waiting on its stdin
    monkeypatch.setattr(fp.os, "cpu_count", lambda: 1)
    assert FigureProcess()._proc is None


def test_the_helper_imports_nothing_else_of_the_report() -> None:
    code = (
        "import json, sys, spinefuse.report.figure_process, spinefuse.report.drawing; "
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith('spinefuse'))))"
    )
    loaded = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, check=True).stdout)
    assert "spinefuse.report.drawing" in loaded
    assert not {"spinefuse.report.document", "spinefuse.report.figure", "spinefuse.fusion"} & set(loaded)
    assert "numpy" not in json.loads(
        subprocess.run(
            [sys.executable, "-c", code.replace("m.startswith('spinefuse')", "m == 'numpy'")],
            capture_output=True,
            check=True,
        ).stdout
    )


def test_the_package_names_resolve_where_they_live() -> None:
    assert sorted(report._HOMES) == sorted(report.__all__)
    for name in report.__all__:
        assert getattr(report, name) is getattr(
            __import__(f"spinefuse.report.{report._HOMES[name]}", fromlist=[name]), name
        )
    with pytest.raises(AttributeError, match="no_such_name"):
        report.no_such_name  # noqa: B018

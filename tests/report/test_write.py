"""write_report: the five files, consistent with each other, written whole or not at all."""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path

import pytest

import spinefuse.fsutil as fsutil
import spinefuse.report.write as write_module
from spinefuse.errors import ConfigError
from spinefuse.report import (
    FILE_NAMES,
    ReportFiles,
    levels_csv,
    report_html,
    report_json,
    report_markdown,
    write_report,
)
from spinefuse.results import Analysis

NAMES = {"report.json", "levels.csv", "levels.png", "report.md", "report.html"}


def test_write_report_writes_the_five_files(analysis: Analysis, tmp_path: Path) -> None:
    out = tmp_path / "new" / "report"
    files = write_report(analysis, out)
    assert isinstance(files, ReportFiles) and files == ReportFiles(*(out / n for n in FILE_NAMES))
    assert {p.name for p in out.iterdir()} == NAMES == {p.name for p in files}
    doc = json.loads(files.json.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in report.json"))
    assert doc["input_sha256"] == analysis.input_sha256
    assert files.csv.read_text() == levels_csv(analysis)
    png = files.png.read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    assert files.json.read_text() == report_json(analysis)
    assert files.md.read_text() == report_markdown(analysis, figure_name="levels.png")
    assert files.html.read_text() == report_html(analysis, png)
    assert f"data:image/png;base64,{base64.b64encode(png).decode()}" in files.html.read_text()

    files.json.write_text("old")
    assert write_report(analysis, out) == files  # overwrites in place
    assert files.json.read_text() != "old" and {p.name for p in out.iterdir()} == NAMES


def test_a_failing_renderer_writes_nothing(
    analysis: Analysis, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: object, **kwargs: object) -> str:
        raise RuntimeError("renderer broke")

    monkeypatch.setattr(write_module, "report_html", broken)
    with pytest.raises(RuntimeError, match="renderer broke"):
        write_report(analysis, tmp_path / "missing")
    assert not (tmp_path / "missing").exists()

    out = tmp_path / "existing"
    out.mkdir()
    (out / "report.json").write_text("old")
    with pytest.raises(RuntimeError, match="renderer broke"):
        write_report(analysis, out)
    assert [p.name for p in out.iterdir()] == ["report.json"] and (out / "report.json").read_text() == "old"


def test_a_failing_write_leaves_no_file_and_no_temporary(
    analysis: Analysis, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = fsutil.write_new_file
    written: list[Path] = []

    def fails_on_the_fourth(path: Path, data: bytes) -> None:
        if len(written) == 3:
            path.write_bytes(data[:10])  # a partial temporary, as a full disk would leave
            raise OSError(28, "No space left on device")
        real(path, data)
        written.append(path)

    monkeypatch.setattr(fsutil, "write_new_file", fails_on_the_fourth)
    out = tmp_path / "out"
    out.mkdir()
    (out / "levels.csv").write_text("old")
    with pytest.raises(OSError, match="No space left"):
        write_report(analysis, out)
    assert len(written) == 3 and all(
        p.parent.parent == out.parent and p.parent.name.endswith(".partial") for p in written
    )
    assert [p.name for p in out.iterdir()] == ["levels.csv"] and (out / "levels.csv").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def _state(out: Path) -> dict[str, bytes] | None:
    return {p.name: p.read_bytes() for p in out.iterdir()} if out.exists() else None


@pytest.mark.parametrize("exchange", [True, False], ids=["exchange", "two-renames"])
def test_an_interrupted_write_leaves_the_old_report_or_the_new_one(
    analysis: Analysis, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, exchange: bool
) -> None:
    out = tmp_path / "out"
    write_report(analysis, out)
    new = _state(out)
    old = {name: f"old {name}".encode() for name in NAMES}
    real_replace, real_exchange = os.replace, fsutil._exchange
    outcomes = set()
    for k in range(1, 7):  # stop at each rename in turn (a kill at that point)
        for name, data in old.items():
            (out / name).write_bytes(data)
        calls = 0

        def step(k: int = k) -> None:
            nonlocal calls
            calls += 1
            if calls == k:
                raise KeyboardInterrupt

        def replace(src: object, dst: object) -> None:
            step()
            real_replace(src, dst)  # type: ignore[arg-type]

        def exchanged(a: Path, b: Path) -> bool:
            step()
            return exchange and real_exchange(a, b)

        with monkeypatch.context() as m:
            m.setattr(os, "replace", replace)
            m.setattr(fsutil, "_exchange", exchanged)
            try:
                write_report(analysis, out)
                outcomes.add("new")
            except KeyboardInterrupt:
                outcomes.add("interrupted")
        state = _state(out)
        if exchange:  # one step: the old report or the new one, always there
            assert state in (old, new), k
        else:  # the old one renamed aside first: old, new, or (between the renames) none; never a mix
            assert state in (old, new, None), k
            if state is None:
                (aside,) = (p for p in tmp_path.iterdir() if p.name.startswith(".out.old-"))
                assert _state(aside) == old
                real_replace(aside, out)
        assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]
    assert outcomes == {"new", "interrupted"}


def test_a_folder_holding_other_files_is_refused(analysis: Analysis, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "report.json").write_text("old")
    with pytest.raises(ConfigError, match=r"out: holds files that are not part of this output \(notes.txt\)"):
        write_report(analysis, out)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "report.json"]
    assert (out / "notes.txt").read_text() == "mine" and (out / "report.json").read_text() == "old"


def test_a_timed_report_records_its_own_rendering_in_every_file(analysis: Analysis, tmp_path: Path) -> None:
    """`timed=True` (the command line): report.figure and report enter the analysis' timings, and the
    written report.json and report.md show them; without it the files depend on the analysis only."""
    from dataclasses import replace

    mine = replace(analysis, timings_s=dict(analysis.timings_s))
    files = write_report(mine, tmp_path / "r", timed=True)
    stages = json.loads(files.json.read_text())["timings_s"]
    assert stages == mine.timings_s and 0 < stages["report.figure"] <= stages["report"]
    assert files.md.read_text() == report_markdown(mine, figure_name="levels.png")
    assert "report.figure" in files.md.read_text()
    plain = write_report(analysis, tmp_path / "plain")
    assert "report.figure" not in json.loads(plain.json.read_text())["timings_s"]

"""The paper's figures and tables: what is plotted (not pixels), the files and the index."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spinefuse.evaluate.levels import LevelScore, SessionScores
from spinefuse.figures import (
    FigureResult,
    choose_cases,
    figure_facet_errors,
    figure_force_over_vertebra,
    figure_force_vs_setpoint,
    figure_predictions,
    figure_signals,
    make_figures,
    table_ii,
    table_iv_result,
    write_figures,
)
from spinefuse.figures.force import ForceFigureConfig


def _level(level: str, a: float, b: float, correct: bool, d: float | None) -> dict[str, Any]:
    return {
        "level": level,
        "labelled_start_mm": a,
        "labelled_end_mm": b,
        "predicted_start_mm": None if d is None else a + 1,
        "predicted_end_mm": None if d is None else b + 1,
        "iou": 0.8 if correct else 0.1,
        "correct": correct,
        "distance_mm": d,
        "n_runs": 1,
    }


def _fusion_doc() -> dict[str, Any]:
    def session(name: str, correct: list[bool], d: list[float | None]) -> dict[str, Any]:
        levels = [
            _level(lv, 10.0 * k, 10.0 * k + 8, c, dd)
            for k, (lv, c, dd) in enumerate(zip(["L5", "L4", "L3"], correct, d, strict=True))
        ]
        return {"session": name, "levels": levels}

    return {
        "simulated": True,
        "correct_by_seed": {"force": [2, 1], "us": [1, 1], "fusion": [3, 3]},
        "sessions": {
            "force": {
                "0": [session("a", [True, True, False], [1.0, 2.0, 9.0])],
                "1": [session("a", [True, False, False], [1.0, 5.0, None])],
            },
            "us": {"0": [session("a", [True, False, False], [3.0, None, None])]},
            "fusion": {"0": [session("a", [True, True, True], [1.0, 1.0, 4.0])]},
        },
    }


def _report(sid: str, corruptions: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
    x = np.linspace(0.0, 200.0, 50)
    levels = [
        {"level": lv, "start_mm": 30.0 * k + 20, "end_mm": 30.0 * k + 40} for k, lv in enumerate("54321")
    ]
    for lv in levels:
        lv["level"] = "L" + lv["level"]
    scored = [LevelScore("L5", (20.0, 40.0), (21.0, 41.0), 0.9, True, 1.0, 1)] + [
        LevelScore(f"L{k}", (30.0 * (5 - k) + 20, 30.0 * (5 - k) + 40), None, 0.0, False, None, 0)
        for k in (4, 3, 2, 1)
    ]
    methods = {
        v: {
            "variant": v,
            "name": v.title(),
            "ran": True,
            "reason": None,
            "abstained": False,
            "levels": [
                {"level": "L5", "start_mm": 21.0, "end_mm": 41.0, "centre_mm": 31.0, "confidence": 0.9}
            ],
            "scores": SessionScores(tuple(scored), session=sid).to_dict(),
        }
        for v in ("force", "us", "fusion")
    }
    return {
        "session_id": sid,
        "simulated": True,
        "session": {
            "metadata": {"bmi": 24.0, "force_setpoint_n": 15.0, "extra": {"corruptions": corruptions}}
        },
        "signals": {
            "positions_mm": x.tolist(),
            "force": {"values": rng.random(50).tolist()},
            "us": {"values": rng.random(50).tolist()},
        },
        "labels": {"levels": levels},
        "methods": methods,
    }


def _cohort(root: Path) -> list[dict[str, Any]]:
    rng = np.random.default_rng(0)
    reports = [
        _report("clean", {"visibility": 1.0}, rng),
        _report("blurry", {"visibility": 0.3, "coupling": 0.6, "device_noise": 0.4}, rng),
        _report("moving", {"motion": {"events": 2}, "muscularity_boost": 0.3}, rng),
    ]
    for r in reports:
        d = root / "sessions" / r["session_id"]
        d.mkdir(parents=True)
        (d / "report.json").write_text(json.dumps(r))
    return reports


def _study() -> dict[str, Any]:
    return {
        "simulated": True,
        "folds": 2,
        "table_ii": [
            {"architecture": "resnet18", "random": {"mean": 0.7, "std": 0.05, "folds": [0.65, 0.75]}}
        ],
        "best": ["resnet18", "random"],
        "test": {"confusion": [[40, 10], [5, 45]], "accuracy": 0.85, "n": 100, "subjects": ["D1-S01"]},
    }


@pytest.fixture(scope="module")
def force_figure() -> FigureResult:
    return figure_force_vs_setpoint(ForceFigureConfig())


def test_force_vs_setpoint_has_three_setpoints_per_bmi_group_rising(force_figure: FigureResult) -> None:
    groups = force_figure.data["groups"]
    assert len(groups) == 2
    assert groups[0]["bmi"] < 23 < groups[1]["bmi"]
    for g in groups:
        assert [t["setpoint_n"] for t in g["traces"]] == [2.0, 10.0, 15.0]
        amps = [t["mean_spike_amplitude_n"] for t in g["traces"]]
        assert amps[0] < amps[1] < amps[2], amps
    assert force_figure.simulated and force_figure.caption.startswith("SIMULATED")
    axes = force_figure.figure.axes  # type: ignore[union-attr]
    assert len(axes) == 2 and all(len(ax.lines) == 3 for ax in axes)
    np.testing.assert_array_equal(axes[0].lines[1].get_ydata(), groups[0]["traces"][1]["fy_n"])


def test_force_over_vertebra_spans_the_vertebra() -> None:
    r = figure_force_over_vertebra(ForceFigureConfig())
    a, b = r.data["extent_mm"]
    x = r.data["positions_mm"]
    assert x.min() < a < r.data["apex_mm"] < b < x.max()
    fy = r.data["fy_n"]
    inside = (x >= a) & (x < b)
    assert np.ptp(fy[inside]) > np.ptp(fy[~inside]) * 0.5
    assert "SIMULATED" in r.caption


def test_table_iv_data_equals_fusion_json() -> None:
    doc = _fusion_doc()
    r = table_iv_result(doc)
    rows = {row["method"]: row for row in r.data["rows"]}
    for variant, name in (("force", "Force"), ("us", "US"), ("fusion", "Fusion")):
        sessions = doc["sessions"][variant]["0"]
        levels = [lv for s in sessions for lv in s["levels"]]
        assert rows[name]["n_correct"] == sum(lv["correct"] for lv in levels)
        assert rows[name]["n_levels"] == len(levels)
        d = [lv["distance_mm"] for lv in levels if lv["distance_mm"] is not None]
        assert rows[name]["distance_mean_mm"] == pytest.approx(np.mean(d))
    assert "| Fusion | 20/20 | 3/3 |" in r.tables["md"]
    assert r.tables["csv"].splitlines()[0].startswith("method,")
    assert r.data["seeds"] == ["0", "1"] and r.caption.startswith("SIMULATED")


def test_table_ii_sets_ours_beside_the_paper() -> None:
    r = table_ii(_study())
    assert r.data["rows"][0]["mean"] == 0.7 and r.data["rows"][0]["paper"] == (0.817, 0.118)
    assert "| resnet18 | random init | 0.700 ± 0.050 | 0.817 ± 0.118 |" in r.tables["md"]


def test_cases_chosen_by_conditions_and_signals_plotted_exactly(tmp_path: Path) -> None:
    from spinefuse.figures import load_reports

    reports = _cohort(tmp_path)
    cases = choose_cases(load_reports(tmp_path))
    assert {c: r.session_id for c, (r, _) in cases.items()} == {
        "good": "clean",
        "noisy US": "blurry",
        "noisy force": "moving",
    }
    fig = figure_signals(cases)
    by_id = {r["session_id"]: r for r in reports}
    for case, (report, _why) in cases.items():
        plotted = fig.data["cases"][case]
        src = by_id[report.session_id]["signals"]
        assert plotted["positions_mm"] == src["positions_mm"]
        assert plotted["force"] == src["force"]["values"]
        assert plotted["us"] == src["us"]["values"]
        assert [lv["level"] for lv in plotted["labelled"]] == ["L5", "L4", "L3", "L2", "L1"]
    line = fig.figure.axes[1].lines  # type: ignore[union-attr]
    assert list(line[0].get_ydata()) == by_id["blurry"]["signals"]["force"]["values"]
    assert "blurry" in fig.caption and "US visibility 0.30" in fig.caption
    assert "2 subject-motion events" in fig.caption
    pred = figure_predictions(cases)
    fusion = pred.data["cases"]["good"]["methods"]["fusion"]
    assert fusion["segments"] == [{"level": "L5", "start_mm": 21.0, "end_mm": 41.0}]
    assert (fusion["name"], fusion["ran"], fusion["n_correct"], fusion["n_levels"]) == ("Fusion", True, 1, 5)
    assert list(pred.data["cases"]["noisy US"]["methods"]) == ["force", "us", "fusion"]


def test_write_figures_writes_every_format_and_indexes_every_caption(tmp_path: Path) -> None:
    doc = {
        "simulated": True,
        "table": {
            "n": 4,
            "within": 3,
            "within_mean_mm": 1.0,
            "within_std_mm": 0.5,
            "beyond": 1,
            "beyond_mean_mm": 7.0,
            "beyond_std_mm": 0.0,
            "threshold_mm": 5.0,
        },
        "detections": [{"level": "L3", "side": "left", "error_mm": e} for e in (1.0, 0.5, 1.5, 7.0)],
        "chance": {"mean_error_mm": 12.0},
    }
    results = [figure_facet_errors(doc), table_iv_result(_fusion_doc())]
    assert results[0].data["within"] == 3
    index = write_figures(results, tmp_path / "figs")
    for fmt in ("pdf", "svg", "png"):
        assert (tmp_path / "figs" / f"facet_errors.{fmt}").stat().st_size > 0
    assert (tmp_path / "figs" / "table_iv.md").is_file() and (tmp_path / "figs" / "table_iv.csv").is_file()
    md, page = index.read_text(), (tmp_path / "figs" / "index.html").read_text()
    for r in results:
        assert r.caption in md
    assert "SIMULATED" in md and "SIMULATED" in page
    assert not list((tmp_path / "figs").glob(".*partial"))


def test_make_figures_skips_missing_fusion_results_and_says_so(tmp_path: Path) -> None:
    results = tmp_path / "results"
    (results / "cnn").mkdir(parents=True)
    (results / "cnn" / "study.json").write_text(json.dumps(_study()))
    _cohort(results / "cohort")
    index, made = make_figures(results, tmp_path / "out", force_figures=False)
    by_name = {r.name: r for r in made}
    assert by_name["table_iv"].skipped and not by_name["table_ii"].skipped
    assert not by_name["signals_cases"].skipped
    text = index.read_text()
    assert f"table_iv: skipped, missing {results / 'fusion' / 'fusion.json'}" in text
    assert "facet_errors: skipped" in text
    assert (tmp_path / "out" / "table_ii.csv").is_file() and (
        tmp_path / "out" / "signals_cases.svg"
    ).is_file()


def test_figures_command_skips_missing_inputs(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from spinefuse_cli.main import app

    results = tmp_path / "results"
    (results / "cnn").mkdir(parents=True)
    (results / "cnn" / "study.json").write_text(json.dumps(_study()))
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["figures", str(results), "--out", str(out), "--no-force-figures"])
    assert result.exit_code == 0, result.output
    assert "skipped table_iv: missing" in result.output
    assert (out / "table_ii.md").is_file() and "table_iv: skipped" in (out / "index.md").read_text()
    missing = CliRunner().invoke(app, ["figures", str(tmp_path / "nope"), "--out", str(out)])
    assert missing.exit_code == 1 and "no such folder" in missing.stderr


def test_corrupt_inputs_are_reported_as_corrupt_not_missing(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    results = tmp_path / "results"
    (results / "cnn").mkdir(parents=True)
    (results / "cnn" / "study.json").write_text(json.dumps({"simulated": True}))  # no table_ii
    (results / "fusion").mkdir()
    (results / "fusion" / "fusion.json").write_text('{"sessions": ')  # cut short
    (results / "cohort" / "sessions" / "s1").mkdir(parents=True)
    (results / "cohort" / "sessions" / "s1" / "report.json").write_bytes(b"\xff\xfe not text")
    with caplog.at_level("WARNING", logger="spinefuse"):
        index, made = make_figures(results, tmp_path / "out", force_figures=False)
    by_name = {r.name: r for r in made}
    fusion = results / "fusion" / "fusion.json"
    assert by_name["table_iv"].reason.startswith(f"{fusion}: not a valid fusion study (fusion.json)")
    assert by_name["table_iv"].reason.endswith("(corrupt, not missing)")
    assert by_name["table_ii"].reason == f"{results / 'cnn' / 'study.json'} holds no 'table_ii' section"
    report = results / "cohort" / "sessions" / "s1" / "report.json"
    assert (
        by_name["signals_cases"].reason.startswith("no readable ")
        and "1 corrupt" in by_name["signals_cases"].reason
    )
    assert f"{report}: not a session report (not UTF-8 text" in by_name["signals_cases"].reason
    assert by_name["facet_errors"].reason == f"missing {results / 'facet' / 'facets.json'}"
    text = index.read_text()
    assert f"table_iv: skipped, {fusion}: not a valid fusion study" in text
    assert f"table_iv: skipped, missing {fusion}" not in text
    assert any(str(report) in r.getMessage() and r.levelname == "WARNING" for r in caplog.records)
    assert any(str(fusion) in r.getMessage() and r.levelname == "WARNING" for r in caplog.records)


def test_one_corrupt_session_report_is_skipped_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from spinefuse.figures import load_reports

    reports = _cohort(tmp_path)
    bad = tmp_path / "sessions" / "zz-broken" / "report.json"
    bad.parent.mkdir()
    bad.write_text("[]")
    odd = tmp_path / "sessions" / "zz-odd" / "report.json"  # JSON, but not a report's
    odd.parent.mkdir()
    odd.write_text(json.dumps(reports[0] | {"methods": {"us": {"ran": "yes", "levels": []}}}))
    unreadable: list[str] = []
    with caplog.at_level("WARNING", logger="spinefuse"):
        loaded = load_reports(tmp_path, unreadable)
    assert [r.session_id for r in loaded] == sorted(r["session_id"] for r in reports)
    assert unreadable == [
        f"{bad}: a session report must hold a JSON object, not array",
        f"{odd}: methods/us/ran: must be true or false",
    ]
    assert [r.getMessage() for r in caplog.records] == [f"figures: skipped {u}" for u in unreadable]

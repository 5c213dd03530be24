"""Cohort tables: numbers worked out by hand from per-session scores, failures listed, SIMULATED marked."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import pytest

import spinefuse.fsutil as fsutil
from spinefuse.cohort import group_rows, load_results, write_cohort_report
from spinefuse.cohort.aggregate import bmi_group
from spinefuse.cohort.render import REPORT_FILES
from spinefuse.cohort.run import RUN_KIND
from spinefuse.evaluate.levels import LevelScore, SessionScores
from spinefuse.levels.scheme import LEVELS


def _scores(correct: list[bool], distances: list[float | None]) -> dict[str, Any]:
    levels = tuple(
        LevelScore(
            level,
            (10.0 * k, 10.0 * k + 8.0),
            None if d is None else (10.0 * k + d, 10.0 * k + 8.0 + d),
            0.8 if ok else (0.2 if d is not None else 0.0),
            ok,
            d,
            0 if d is None else 1,
        )
        for k, (level, ok, d) in enumerate(zip(LEVELS, correct, distances, strict=True))
    )
    return SessionScores(levels=levels).to_dict()


T, F = True, False
SESSIONS: list[dict[str, Any]] = [
    {
        "session_id": "s1",
        "subject_id": "A",
        "bmi": 21.0,
        "force_setpoint_n": 10.0,
        "speed_mm_s": 20.0,
        "split": "test",
        "status": "computed",
        "simulated": True,
        "methods": {
            "force": _scores([T, T, F, F, F], [1.0, 2.0, None, 3.0, 10.0]),
            "us": _scores([T, F, F, F, F], [5.0] * 5),
            "fusion": _scores([T] * 5, [0.5] * 5),
        },
    },
    {
        "session_id": "s2",
        "subject_id": "A",
        "bmi": 21.0,
        "force_setpoint_n": 10.0,
        "speed_mm_s": 40.0,
        "split": "test",
        "status": "cached",
        "simulated": True,
        "methods": {
            "force": _scores([T] * 5, [1.0] * 5),
            "us": "no ultrasound frames",
            "fusion": _scores([T, T, T, T, F], [0.5, 0.5, 0.5, 0.5, None]),
        },
    },
    {
        "session_id": "s3",
        "subject_id": "B",
        "bmi": 25.0,
        "force_setpoint_n": 15.0,
        "speed_mm_s": 20.0,
        "split": "train",
        "status": "computed",
        "simulated": True,
        "methods": {
            "force": _scores([T, F, F, F, F], [4.0, 6.0, None, None, None]),
            "us": _scores([F] * 5, [None] * 5),
            "fusion": _scores([T] * 5, [2.0] * 5),
        },
    },
    {
        "session_id": "s4",
        "subject_id": "B",
        "bmi": 25.0,
        "status": "failed",
        "error": "/data/B/s4.mcap: cannot tell the recording format <garbage>",
    },
    {  # no labels; BMI only in the recording's metadata; not simulated
        "session_id": "s5",
        "subject_id": "C",
        "status": "computed",
        "simulated": False,
        "recording": {"bmi": 30.0},
        "methods": {"force": None, "us": None, "fusion": None},
    },
]


def _write_run(out: Path) -> None:
    entries = []
    for s in SESSIONS:
        entry = {k: s.get(k) for k in ("session_id", "subject_id", "bmi", "force_setpoint_n", "speed_mm_s")}
        entry |= {
            "path": f"/data/{s['subject_id']}/{s['session_id']}.mcap",
            "dataset": 2,
            "split": s.get("split"),
        }
        entry |= {"status": s["status"], "error": s.get("error"), "simulated": s.get("simulated")}
        if s["status"] != "failed":
            entry["result"] = f"sessions/{s['session_id']}"
            methods = {
                v: {
                    "ran": not isinstance(m, str),
                    "reason": m if isinstance(m, str) else None,
                    "levels": [],
                    "scores": None if isinstance(m, str) else m,
                }
                for v, m in s["methods"].items()
            }
            doc = {
                "simulated": s["simulated"],
                "labelled": any(isinstance(m, dict) for m in s["methods"].values()),
                "recording": s.get("recording", {}),
                "methods": methods,
            }
            (out / "sessions" / s["session_id"]).mkdir(parents=True)
            (out / "sessions" / s["session_id"] / "result.json").write_text(json.dumps(doc))
        entries.append(entry)
    counts = {"computed": 3, "cached": 1, "failed": 1}
    (out / "run.json").write_text(json.dumps({"kind": RUN_KIND, "sessions": entries, "counts": counts}))


def _rows(path: Path) -> dict[tuple[str, str, str], dict[str, str]]:
    with path.open() as f:
        return {(r["grouping"], r["group"], r["method"]): r for r in csv.DictReader(f)}


def _std(values: list[float]) -> float:
    mean = sum(values) / len(values)
    return math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))


def test_tables_add_up_by_hand(tmp_path: Path) -> None:
    _write_run(tmp_path)
    report = write_cohort_report(tmp_path)
    rows = _rows(report.files.groups_csv)

    def check(
        key: tuple[str, str, str], sessions: int, scored: int, correct: int, levels: int, d: list[float]
    ) -> None:
        r = rows[key]
        assert (int(r["n_sessions"]), int(r["n_scored"])) == (sessions, scored), key
        assert (int(r["n_correct"]), int(r["n_levels"]), int(r["n_distances"])) == (
            correct,
            levels,
            len(d),
        ), key
        assert float(r["distance_mean_mm"]) == pytest.approx(sum(d) / len(d), abs=1e-6), key
        assert float(r["distance_std_mm"]) == pytest.approx(_std(d), abs=1e-6), key

    # subject A: s1 and s2; force 2 + 5 correct of 10, distances 1, 2, 3, 10 and five times 1
    check(("subject", "A", "force"), 2, 2, 7, 10, [1, 2, 3, 10, 1, 1, 1, 1, 1])
    check(("subject", "A", "us"), 2, 1, 1, 5, [5] * 5)  # US did not run on s2
    check(("subject", "A", "fusion"), 2, 2, 9, 10, [0.5] * 9)
    check(("subject", "B", "force"), 1, 1, 1, 5, [4, 6])  # s4 failed: not counted
    assert rows[("subject", "B", "us")]["distance_mean_mm"] == ""  # nothing predicted
    assert rows[("subject", "C", "force")]["n_scored"] == "0"  # no labels
    # BMI: A (21) below 23; B (25) and C (30, from the recording) from 23
    check(("bmi", "< 23", "force"), 2, 2, 7, 10, [1, 2, 3, 10, 1, 1, 1, 1, 1])
    check(("bmi", "≥ 23", "force"), 2, 1, 1, 5, [4, 6])
    check(("set point", "10 N", "fusion"), 2, 2, 9, 10, [0.5] * 9)
    check(("set point", "15 N", "fusion"), 1, 1, 5, 5, [2] * 5)
    check(("speed", "20 mm/s", "force"), 2, 2, 3, 10, [1, 2, 3, 10, 4, 6])
    check(("speed", "40 mm/s", "force"), 1, 1, 5, 5, [1] * 5)
    assert ("speed", "unknown", "force") in rows  # s5 has no speed
    # the paper's optimal parameters: s1 (BMI 21, 10 N, 20 mm/s) and s3 (BMI 25, 15 N, 20 mm/s)
    check(("parameters", "optimal (paper's rule)", "force"), 2, 2, 3, 10, [1, 2, 3, 10, 4, 6])
    check(("all", "all", "fusion"), 4, 3, 14, 15, [0.5] * 9 + [2] * 5)
    check(("split", "test", "force"), 2, 2, 7, 10, [1, 2, 3, 10, 1, 1, 1, 1, 1])
    assert ("split", "(in no split)", "force") in rows
    assert {r["simulated"] for k, r in rows.items() if k[1] == "A"} == {"yes"}
    assert rows[("all", "all", "force")]["simulated"] == "some"

    with report.files.failures_csv.open() as f:
        failures = list(csv.DictReader(f))
    assert [(r["session_id"], r["path"]) for r in failures] == [("s4", "/data/B/s4.mcap")]
    md = report.files.md.read_text()
    assert "SIMULATED: 3 of 4 sessions are simulated" in md
    assert "| B (SIMULATED) | 1 | 1/5 (20 %) | 5.00 ± 1.00 |" in md
    assert "/data/B/s4.mcap: cannot tell the recording format" in md
    assert "s2 | US | not run: no ultrasound frames" in md
    page = report.files.html.read_text()
    assert "SIMULATED" in page and "&lt;garbage&gt;" in page and "<garbage>" not in page
    assert "<script" not in page and "src=" not in page and "<link" not in page  # self-contained
    with report.files.sessions_csv.open() as f:
        per_session = list(csv.DictReader(f))
    assert len(per_session) == 4 * 3  # completed sessions × methods
    assert {r["simulated"] for r in per_session if r["session_id"] == "s5"} == {"no"}


def test_the_report_is_written_whole_or_not_at_all(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _write_run(tmp_path)
    real = fsutil.write_new_file
    calls = []

    def fail_on_the_fourth(path: Path, data: bytes) -> None:
        calls.append(path)
        if len(calls) == 4:
            raise OSError("disk full")
        real(path, data)

    monkeypatch.setattr(fsutil, "write_new_file", fail_on_the_fourth)
    with pytest.raises(OSError, match="disk full"):
        write_cohort_report(tmp_path)
    assert not (tmp_path / "report").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]
    monkeypatch.setattr(fsutil, "write_new_file", real)
    files = write_cohort_report(tmp_path).files
    assert sorted(p.name for p in (tmp_path / "report").iterdir()) == sorted(REPORT_FILES)
    assert all(p.stat().st_size > 0 for p in files)


def test_the_real_tiny_cohort_sums_its_sessions(reference) -> None:
    results = load_results(reference.out)
    rows = {(r.grouping, r.group, r.method): r for r in group_rows(results)}
    per_subject: dict[tuple[str, str], int] = {}
    levels: dict[tuple[str, str], int] = {}
    distances: dict[str, list[float]] = {}
    for o in reference.run.outcomes:
        doc = json.loads((reference.out / "sessions" / o.session_id / "result.json").read_text())
        for method, m in doc["methods"].items():
            scores = m["scores"]
            assert scores is not None
            key = (o.task.subject_id, method)
            per_subject[key] = per_subject.get(key, 0) + sum(1 for lv in scores["levels"] if lv["correct"])
            levels[key] = levels.get(key, 0) + len(scores["levels"])
            distances.setdefault(method, []).extend(
                lv["distance_mm"] for lv in scores["levels"] if lv["distance_mm"] is not None
            )
    for (subject, method), n in per_subject.items():
        assert rows[("subject", subject, method)].n_correct == n
        assert rows[("subject", subject, method)].n_levels == levels[(subject, method)] == 5
    for method, d in distances.items():
        row = rows[("all", "all", method)]
        assert row.n_distances == len(d)
        if d:
            assert row.distance_mean_mm == pytest.approx(sum(d) / len(d))
            assert row.distance_std_mm == pytest.approx(_std(d))
        else:
            assert row.distance_mean_mm is None
    bmi = {o.task.subject_id: o.task.bmi for o in reference.run.outcomes}
    for group in ("< 23", "≥ 23"):
        members = [s for s, b in bmi.items() if bmi_group(b) == group]
        assert rows[("bmi", group, "fusion")].n_sessions == len(members) > 0
        assert rows[("bmi", group, "fusion")].n_correct == sum(per_subject[(s, "fusion")] for s in members)
    assert results.simulated == "yes"


def test_an_unreadable_result_makes_its_session_a_failure(tmp_path: Path) -> None:
    _write_run(tmp_path)
    s2 = tmp_path / "sessions" / "s2" / "result.json"
    doc = json.loads(s2.read_text())
    doc["methods"]["force"]["ran"] = "yes"  # not a method record
    s2.write_text(json.dumps(doc))
    (tmp_path / "sessions" / "s3" / "result.json").write_text("[]")
    results = load_results(tmp_path)
    failed = {s.session_id: s.error for s in results.failures}
    assert sorted(failed) == ["s2", "s3", "s4"]
    for sid in ("s2", "s3"):
        result = tmp_path / "sessions" / sid / "result.json"
        assert failed[sid] == f"{result}: result missing or unreadable; run `spinefuse cohort run` again"
    rows = {(r.grouping, r.group, r.method): r for r in group_rows(results)}
    assert (rows[("subject", "A", "force")].n_sessions, rows[("subject", "A", "force")].n_correct) == (1, 2)

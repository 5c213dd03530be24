"""report.json and levels.csv: strict JSON with everything, and one CSV row per method × level."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spinefuse.io.fingerprint import input_sha256
from spinefuse.levels.scheme import CLASS_NAMES, LEVELS, N_CLASSES
from spinefuse.report import json_ready, levels_csv, levels_rows, report_dict, report_json
from spinefuse.report.document import LEVELS_COLUMNS
from spinefuse.results import Analysis


def _strict(text: str) -> Any:
    def refuse(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_json_ready_turns_nan_into_null_and_numpy_into_lists() -> None:
    doc = json_ready(
        {
            "nan": float("nan"),
            "arr": np.array([1.5, np.inf, np.nan]),
            "scalar": np.float32(2.0),
            "ints": np.arange(2),
            "flags": np.array([True, False]),
            "tuple": (1, Path("a/b")),
            3: -np.inf,
        }
    )
    assert doc == {
        "nan": None,
        "arr": [1.5, None, None],
        "scalar": 2.0,
        "ints": [0, 1],
        "flags": [True, False],
        "tuple": [1, "a/b"],
        "3": None,
    }
    json.dumps(doc, allow_nan=False)


def test_report_json_puts_number_lists_on_one_line_and_indents_the_rest(analysis: Analysis) -> None:
    text = report_json(analysis)
    lines = text.splitlines()
    values = report_dict(analysis)["signals"]["force"]["values"]
    line = next(ln for ln in lines if ln.lstrip().startswith('"values": ['))
    assert json.loads(line.split(": ", 1)[1].rstrip(",")) == values  # one line, null for NaN
    assert len(values) > 100 and len(lines) < 2000  # not one number per line
    assert lines[0] == "{" and lines[1].startswith('  "') and text.endswith("}\n")
    nested = json_ready({"a": {"b": [np.array([1.0, np.nan]), {"c": []}]}, "d": "é"})
    from spinefuse.report.document import _json_lines

    assert "".join(_json_lines(nested, "")) == (
        '{\n  "a": {\n    "b": [\n      [1.0, null],\n      {\n        "c": []\n      }\n    ]\n  },'
        '\n  "d": "é"\n}'
    )


def test_report_json_is_strict_and_holds_provenance_signals_and_methods(analysis: Analysis) -> None:
    doc = _strict(report_json(analysis))
    assert doc == report_dict(analysis)
    assert doc["report_version"] == 1 and doc["simulated"] is True
    assert doc["input_sha256"] == input_sha256(analysis.source) == analysis.input_sha256
    assert doc["source"] == str(analysis.source) and doc["created"] == analysis.created
    assert doc["software"]["spinefuse"] and doc["software"]["torch"]
    models = doc["models"]
    assert models["frame_cnn"]["weights_sha256"] == analysis.models["frame_cnn"]["weights_sha256"]
    for variant in ("fusion", "force", "us"):
        sha = models["localisers"][variant]["weights_sha256"]
        assert len(sha) == 64 and sha == analysis.models["localisers"][variant]["weights_sha256"]
    assert doc["options"]["signals"]["force"]["name"] == analysis.signals.settings.force.name
    assert doc["class_names"] == list(CLASS_NAMES)
    assert doc["timings_s"].keys() == analysis.timings_s.keys()
    assert doc["session"]["metadata"]["session_id"] == doc["session_id"] == "S1-10N-40mms"

    n = analysis.signals.grid.n
    sig = doc["signals"]
    assert (
        sig["positions_mm"] == analysis.signals.grid.positions_mm.tolist() and len(sig["positions_mm"]) == n
    )
    assert sig["missing"] == {}
    assert sig["settings"] == analysis.signals.settings.to_dict()
    force, us = analysis.signals.force, analysis.signals.us
    assert force is not None and us is not None
    assert sig["force"]["values"] == [None if math.isnan(v) else v for v in force.values.tolist()]
    assert sig["force"]["filtered_n"] == force.filtered_n.tolist() and len(sig["force"]["valid"]) == n
    assert sig["us"]["values"] == [None if math.isnan(v) else v for v in us.values.tolist()]
    assert sig["us"]["valid"] == us.valid.tolist() and sig["us"]["source"] == "frames"

    assert list(doc["methods"]) == list(analysis.methods)
    for variant, method in analysis.methods.items():
        entry = doc["methods"][variant]
        loc = method.localisation
        assert loc is not None and method.scores is not None
        assert entry["ran"] is True and entry["reason"] is None and entry["name"] == method.name
        assert entry["classes"] == loc.classes.tolist() and len(entry["classes"]) == n
        assert np.asarray(entry["probabilities"]).shape == (N_CLASSES, n)
        assert entry["levels"] == [json_ready(lv.to_dict()) for lv in method.levels]
        for lv in entry["levels"]:
            assert len(lv["base_position_m"]) == 3
        assert entry["scores"] == json_ready(method.scores.to_dict())
        assert entry["scores"]["n_levels"] == 5
        if variant == "fusion":
            assert len(entry["relied_on"]) == n and set(entry["relied_on"]) <= {"force", "us", "either"}
            assert all(lv["reliance"] is not None for lv in entry["levels"])
        else:
            assert entry["relied_on"] is None
    assert analysis.labels is not None
    assert doc["labels"] == analysis.labels.to_dict() and len(doc["labels"]["levels"]) == 5


def test_method_not_run_keeps_its_reason_in_json(no_frames: Analysis) -> None:
    doc = _strict(report_json(no_frames))
    reason = no_frames.signals.missing["us"]
    assert "no ultrasound frames" in reason
    assert doc["signals"]["missing"] == {"us": reason} and doc["signals"]["us"] is None
    entry = doc["methods"]["us"]
    assert entry["ran"] is False and entry["reason"] == reason
    assert entry["classes"] is None and entry["levels"] == [] and entry["scores"] is None
    assert doc["methods"]["force"]["ran"] is True
    assert len(doc["methods"]["force"]["classes"]) == no_frames.signals.grid.n
    fusion = doc["methods"]["fusion"]  # the force-only levels, saying why
    assert fusion["ran"] is True and fusion["fallback"] == "force" and fusion["inputs_removed"] == ["us"]

    def without_reliance(levels: list[dict[str, object]]) -> list[dict[str, object]]:
        return [{k: v for k, v in lv.items() if k != "reliance"} for lv in levels]

    assert fusion["levels"] and without_reliance(fusion["levels"]) == without_reliance(
        doc["methods"]["force"]["levels"]
    )


def _expected_rows(analysis: Analysis, variant: str) -> int:
    method = analysis.methods[variant]  # type: ignore[index]
    names = {lv.level for lv in method.levels}
    if method.scores is not None:
        names |= {s.level for s in method.scores.levels}
    return len(names)


def test_levels_rows_are_the_methods_levels_and_scores(analysis: Analysis) -> None:
    rows = levels_rows(analysis)
    assert all(tuple(r) == LEVELS_COLUMNS for r in rows)
    for variant, method in analysis.methods.items():
        mine = [r for r in rows if r["method"] == variant]
        assert len(mine) == _expected_rows(analysis, variant) == 5  # all five levels are labelled
        assert [r["level"] for r in mine] == [lv for lv in LEVELS if lv in {r["level"] for r in mine}]
        by_level = {r["level"]: r for r in mine}
        assert method.scores is not None
        for lv in method.levels:
            r = by_level[lv.level]
            assert (r["start_mm"], r["end_mm"], r["centre_mm"]) == (lv.start_mm, lv.end_mm, lv.centre_mm)
            assert (r["confidence"], r["n_runs"], r["abstained"]) == (lv.confidence, lv.n_runs, lv.abstained)
            assert (r["base_x_m"], r["base_y_m"], r["base_z_m"]) == lv.base_position_m
            if lv.reliance is None:
                assert r["relied_on_force"] is None and variant != "fusion"
            else:
                assert (r["relied_on_force"], r["relied_on_us"], r["relied_on_either"]) == (
                    lv.reliance["force"],
                    lv.reliance["us"],
                    lv.reliance["either"],
                )
        predicted = {lv.level for lv in method.levels}
        for s in method.scores.levels:
            r = by_level[s.level]
            assert r["labelled"] is True
            assert (r["labelled_start_mm"], r["labelled_end_mm"]) == s.labelled_mm
            assert (r["iou"], r["correct"], r["distance_mm"]) == (s.iou, s.correct, s.distance_mm)
            if s.level not in predicted:
                assert r["correct"] is False and r["iou"] == 0.0
                assert all(
                    r[c] is None for c in ("start_mm", "end_mm", "centre_mm", "confidence", "base_x_m")
                )
    assert any(r["correct"] for r in rows) and any(r["start_mm"] is None for r in rows)


def test_levels_csv_writes_the_rows_exactly(analysis: Analysis) -> None:
    text = levels_csv(analysis)
    read = list(csv.DictReader(io.StringIO(text)))
    rows = levels_rows(analysis)
    assert text.splitlines()[0] == ",".join(LEVELS_COLUMNS) and len(read) == len(rows)
    for got, want in zip(read, rows, strict=True):
        for column, value in want.items():
            if value is None:
                assert got[column] == "", column
            elif isinstance(value, bool):
                assert got[column] == ("true" if value else "false"), column
            elif isinstance(value, float):
                assert float(got[column]) == value, column  # exact round trip
            else:
                assert got[column] == str(value), column


def test_levels_rows_without_labels_or_with_a_method_not_run(
    unlabelled: Analysis, no_frames: Analysis
) -> None:
    rows = levels_rows(unlabelled)
    assert len(rows) == sum(len(m.levels) for m in unlabelled.methods.values())
    label_columns = LEVELS_COLUMNS[LEVELS_COLUMNS.index("labelled") :]
    assert all(r[c] is None for r in rows for c in label_columns)
    assert _strict(report_json(unlabelled))["labels"] is None

    rows = levels_rows(no_frames)
    assert {r["method"] for r in rows} == {"force", "fusion"}  # fusion gives the force-only levels; US none
    assert len(rows) == 2 * _expected_rows(no_frames, "force")


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_report_json_refuses_nothing_a_nan_in_scores_becomes_null(analysis: Analysis, value: float) -> None:
    from dataclasses import replace

    method = analysis.methods["force"]
    assert method.scores is not None
    broken = replace(method, scores=replace(method.scores, edit=value))
    doc = _strict(report_json(replace(analysis, methods={**analysis.methods, "force": broken})))
    assert doc["methods"]["force"]["scores"]["edit"] is None

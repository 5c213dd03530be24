"""report.json read back typed: every part equals what the analysis wrote; a malformed part is named."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from spinefuse.errors import DocumentError, SchemaError
from spinefuse.fusion.bundle import models_sha256
from spinefuse.report import report_json
from spinefuse.report.reader import (
    LabelledLevel,
    LevelRecord,
    methods_from_dict,
    read_report,
    report_from_dict,
)
from spinefuse.results import Analysis


def _written(analysis: Analysis, folder: Path) -> tuple[Path, dict[str, Any]]:
    path = folder / "report.json"
    path.write_text(report_json(analysis))
    return path, json.loads(path.read_text())


def test_every_part_is_what_the_analysis_wrote(analysis: Analysis, tmp_path: Path) -> None:
    path, doc = _written(analysis, tmp_path)
    report = read_report(path)
    assert report.source == str(path) and report.session_id == doc["session_id"] == "S1-10N-40mms"
    assert report.simulated is True and report.labelled is True
    assert report.metadata == doc["session"]["metadata"] and report.metadata["subject_id"] == "S1"
    assert report.labels == tuple(
        LabelledLevel(s.level, s.start_mm, s.end_mm)
        for s in analysis.labels.levels  # type: ignore[union-attr]
    )
    assert [lv.level for lv in report.labels] == ["L5", "L4", "L3", "L2", "L1"]
    signals = analysis.signals
    assert report.signals.positions_mm == tuple(signals.grid.positions_mm.tolist())
    assert len(report.signals.positions_mm) == signals.grid.n
    assert signals.force is not None and report.signals.force is not None
    for read, held in zip(report.signals.force, signals.force.values.tolist(), strict=True):
        assert read == held or (math.isnan(read) and math.isnan(held))  # null reads as NaN
    assert report.signals.us is not None and len(report.signals.us) == signals.grid.n
    assert report.signals.missing == {}
    assert list(report.methods) == list(analysis.methods) == ["fusion", "force", "us"]
    for variant, method in analysis.methods.items():
        read = report.methods[variant]
        assert (read.variant, read.name, read.ran, read.reason) == (variant, method.name, True, None)
        assert read.levels == tuple(
            LevelRecord(lv.level, lv.start_mm, lv.end_mm, lv.centre_mm, lv.confidence, lv.abstained)
            for lv in method.levels
        )
        assert method.scores is not None and read.scores is not None
        written = doc["methods"][variant]["scores"]
        assert (read.scores.n_correct, read.scores.n_levels) == (written["n_correct"], written["n_levels"])
        assert read.scores.n_levels == 5
        assert read.scores.mean_distance_mm == pytest.approx(method.scores.mean_distance_mm, nan_ok=True)
    assert report.models is not None
    assert report.models.root == analysis.models["root"] and report.models.source == "given"
    assert report.models.sha256 == models_sha256(analysis.models)


def test_a_method_not_run_and_a_missing_signal(no_frames: Analysis, unlabelled: Analysis) -> None:
    report = report_from_dict(json.loads(report_json(no_frames)))
    us = report.methods["us"]
    assert us.ran is False and us.levels == () and us.scores is None
    assert us.reason == no_frames.methods["us"].reason and "no ultrasound frames" in str(us.reason)
    assert report.signals.us is None and report.signals.missing == {"us": us.reason}
    assert report.methods["fusion"].levels == report.methods["force"].levels  # fusion gave force's levels
    bare = report_from_dict(json.loads(report_json(unlabelled)))
    assert bare.labelled is False and bare.labels == ()
    assert all(m.scores is None for m in bare.methods.values())


def test_a_malformed_document_names_the_file_and_the_part(analysis: Analysis, tmp_path: Path) -> None:
    path, good = _written(analysis, tmp_path)

    def problem(edit: Any) -> str:
        doc = json.loads(json.dumps(good))
        edit(doc)
        path.write_text(json.dumps(doc))
        with pytest.raises(SchemaError) as info:
            read_report(path)
        assert info.value.source == str(path)
        return str(info.value)

    assert problem(lambda d: d.pop("methods")) == f"{path}: methods: must be a JSON object, not NoneType"
    assert problem(lambda d: d.update(session_id=7)) == f"{path}: session_id: must be a string"
    assert (
        problem(lambda d: d["methods"]["us"].update(ran=None))
        == f"{path}: methods/us/ran: must be true or false"
    )
    assert problem(lambda d: d["methods"]["force"]["levels"][0].pop("end_mm")) == (
        f"{path}: methods/force/levels/0: no 'end_mm'"
    )
    assert problem(lambda d: d["methods"]["force"].update(scores=[])) == (
        f"{path}: methods/force/scores: must be a JSON object, not list"
    )
    assert problem(lambda d: d["signals"].update(positions_mm="0..200")) == (
        f"{path}: signals/positions_mm: must be a JSON array, not str"
    )
    assert problem(lambda d: d["signals"]["force"].update(values=["high"])).startswith(
        f"{path}: signals/force/values: could not convert string to float"
    )
    assert problem(lambda d: d["labels"]["levels"][0].update(start_mm="x")).startswith(
        f"{path}: labels/levels/0: could not convert"
    )
    path.write_text("[]")
    with pytest.raises(DocumentError, match="a session report must hold a JSON object"):
        read_report(path)


def test_method_records_of_a_cohort_result(analysis: Analysis) -> None:
    """A cohort's result.json carries the methods in report.json's form: the same reader reads them."""
    doc = json.loads(report_json(analysis))
    slim = {
        v: {k: m[k] for k in ("name", "ran", "reason", "abstained", "levels", "scores")}
        for v, m in doc["methods"].items()
    }
    assert methods_from_dict(slim, "result.json") == report_from_dict(doc).methods
    with pytest.raises(SchemaError, match=r"^result.json: methods/fusion: must be a JSON object, not str$"):
        methods_from_dict({"fusion": "did not run"}, "result.json")

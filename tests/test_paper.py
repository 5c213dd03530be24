"""The paper's facts live in `spinefuse.paper`; every table, config and document showing them uses it."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import pytest

from spinefuse import paper, protocol
from spinefuse.evaluate.levels import PAPER_TABLE_IV
from spinefuse.facet.evaluate import CLINICAL_THRESHOLD_MM, PAPER_FACETS
from spinefuse.figures import figure_facet_errors, table_facets, table_ii, table_iii, table_iv_result
from spinefuse.figures.force import ForceFigureConfig
from spinefuse.levels.scheme import CORRECT_IOU
from spinefuse.reproduce import ReproduceConfig
from spinefuse.signals.force_config import ForceFilterConfig
from spinefuse.signals.ultrasound import UltrasoundFilterConfig
from spinefuse.sim.cohort import PAPER_SPLITS, CohortSpec
from spinefuse.studies.cnn import PAPER_FOLDS, table_ii_markdown, table_iii_markdown

README = Path(__file__).resolve().parents[1] / "README.md"


def _session(name: str, correct: list[bool]) -> dict[str, Any]:
    levels = [
        {
            "level": lv,
            "labelled_start_mm": 30.0 * k,
            "labelled_end_mm": 30.0 * k + 15,
            "predicted_start_mm": 30.0 * k + 1,
            "predicted_end_mm": 30.0 * k + 16,
            "iou": 0.9 if c else 0.1,
            "correct": c,
            "distance_mm": 1.0 + k,
            "n_runs": 1,
        }
        for k, (lv, c) in enumerate(zip(["L5", "L4", "L3", "L2"], correct, strict=True))
    ]
    return {"session": name, "levels": levels}


def _md_rows(md: str) -> dict[str, list[str]]:
    """Markdown table rows by their first cell (the header and rule rows left out)."""
    rows = {}
    for line in md.splitlines():
        if line.startswith("|") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells[1:]
    return rows


def test_table_iv_prints_the_paper_module_numbers_beside_ours() -> None:
    doc = {
        "simulated": True,
        "sessions": {v: {"0": [_session("a", [True, True, False, True])]} for v in ("force", "us", "fusion")},
    }
    result = table_iv_result(doc)
    rows = _md_rows(result.tables["md"])
    for method, title in (("force", "Force"), ("us", "US"), ("fusion", "Fusion")):
        ref = paper.TABLE_IV[method]
        paper_correct, ours_correct, paper_distance, _, outcomes, false_positives = rows[title]
        assert paper_correct == f"{ref.n_correct}/{ref.n_levels}" == ref.correct_text
        assert paper_distance == ref.distance_text
        assert ours_correct == "3/4"
        assert (outcomes, false_positives) == ("0 / 1 / 0", "0")  # abstained / wrong / missed
    by_method = {r["method"]: r for r in csv.DictReader(io.StringIO(result.tables["csv"]))}
    assert int(by_method["Fusion"]["paper_n_correct"]) == paper.TABLE_IV["fusion"].n_correct
    assert float(by_method["Force"]["paper_distance_std_mm"]) == paper.TABLE_IV["force"].distance_std_mm
    assert PAPER_TABLE_IV is paper.TABLE_IV and list(paper.TABLE_IV) == ["force", "us", "fusion"]
    assert (
        paper.TABLE_IV["force"].correct_text == "18/20"
        and paper.TABLE_IV["us"].distance_text == "3.22 ± 3.07"
    )


def test_table_ii_and_iii_print_the_paper_module_numbers() -> None:
    study = {
        "simulated": False,
        "folds": 2,
        "table_ii": [
            {
                "architecture": arch,
                "random": {"mean": 0.5, "std": 0.1, "folds": [0.4, 0.6]},
                "finetune": {"mean": 0.6, "std": 0.1, "folds": [0.5, 0.7]},
            }
            for arch in ("resnet18", "vgg11_bn", "mynet")
        ],
        "best": ["resnet18", "finetune"],
        "test": {"confusion": [[40, 10], [5, 45]], "accuracy": 0.85, "n": 100, "subjects": ["S1"]},
    }
    rows = [(r["architecture"], r["mode"], r["paper"]) for r in table_ii(study).data["rows"]]
    assert ("vgg11_bn", "finetune", paper.TABLE_II["vgg11_bn"]["finetune"]) in rows
    assert ("mynet", "random", None) in rows
    md = table_ii(study).tables["md"]
    assert f"| vgg11_bn | random init | 0.500 ± 0.100 | {paper.TABLE_II['vgg11_bn']['random'].text()} |" in md
    t3 = table_iii(study)
    assert t3.data["paper_accuracy"] == paper.TABLE_III.accuracy
    assert _md_rows(t3.tables["md"])["frames"] == ["100", str(paper.TABLE_III.n_frames)]
    assert f"{paper.TABLE_III.accuracy:.3f} over n = {paper.TABLE_III.n_frames:,})" in t3.caption
    assert (
        paper.TABLE_III.n_frames == 2 * 696 and paper.TABLE_II["resnet18"]["random"].text() == "0.817 ± 0.118"
    )


def test_cnn_study_tables_and_json_use_the_paper_module() -> None:
    from spinefuse.studies.cnn import StudyResult

    result = StudyResult(folds={"densenet121": {"random": [0.5, 0.7]}})
    md = table_ii_markdown(result, 2)
    assert f"| densenet121 | 0.600 ± 0.100 | {paper.TABLE_II['densenet121']['random'].text()} |" in md
    test = {"confusion": [[1, 2], [3, 4]], "accuracy": 0.5, "n": 10, "subjects": ["S1"]}
    assert f"(paper: {paper.TABLE_III.accuracy:.3f}, n = 1,392)" in table_iii_markdown(
        test, ("resnet18", "random")
    )
    plain = paper.table_ii_dict()
    assert json.loads(json.dumps(plain)) == plain
    assert plain["resnet18"]["last-layer"] == [0.6, 0.02] and set(plain) == set(paper.TABLE_II)
    assert PAPER_FOLDS == paper.CV_FOLDS == 5


def test_facet_tables_use_the_paper_module() -> None:
    assert PAPER_FACETS.to_dict() == paper.FACETS._asdict() | {"ddof": 0}
    assert paper.FACETS.threshold_mm == CLINICAL_THRESHOLD_MM
    assert paper.FACETS.within + paper.FACETS.beyond == paper.FACETS.n
    doc = {
        "simulated": False,
        "table": {
            "n": 2,
            "within": 1,
            "within_mean_mm": 1.0,
            "within_std_mm": 0.0,
            "beyond": 1,
            "beyond_mean_mm": 7.0,
            "beyond_std_mm": 0.0,
            "threshold_mm": 5.0,
        },
        "detections": [{"error_mm": 1.0, "level": "L5", "side": "left"}, {"error_mm": 7.0, "level": "L4"}],
    }
    tf = table_facets(doc)
    assert tf.data["paper"] == PAPER_FACETS.to_dict()
    within = next(r for r in csv.DictReader(io.StringIO(tf.tables["csv"])) if r["group"] == "within")
    assert int(within["paper_planes"]) == paper.FACETS.within
    assert float(within["paper_mean_mm"]) == paper.FACETS.within_mean_mm
    fig = figure_facet_errors(doc)
    assert f"(paper: {paper.FACETS.within_text}, the other {paper.FACETS.beyond_text})" in fig.caption
    assert "37/40 at 2.08 ± 2.63 mm, the other 3 at 8.43 ± 8.98 mm" in fig.caption


def test_configs_default_to_the_paper_module() -> None:
    force = ForceFilterConfig()
    assert (force.order, force.drift_cutoff, force.lowpass_cutoff) == tuple(paper.FORCE_FILTER[:3])
    authors = ForceFilterConfig.preset("authors-code")
    assert (authors.drift_cutoff, authors.lowpass_cutoff, authors.normalised) == tuple(
        paper.AUTHORS_FORCE_FILTER[1:]
    )
    assert authors.pairing_rate_hz == paper.AUTHORS_PAIRING_RATE_HZ
    us = UltrasoundFilterConfig()
    assert (us.order, us.lowpass_cutoff) == (paper.US_FILTER.order, paper.US_FILTER.lowpass_cutoff)
    assert (
        UltrasoundFilterConfig.preset("authors-code").lowpass_cutoff == paper.AUTHORS_US_FILTER.lowpass_cutoff
    )
    repro = ReproduceConfig()
    assert (
        repro.subjects == ((1, 19), (2, 13), (3, 19)) == tuple((r.dataset, r.subjects) for r in paper.TABLE_I)
    )
    assert repro.setpoints_n == paper.table_i(2).setpoints_n and repro.architectures == tuple(paper.TABLE_II)
    spec = CohortSpec()
    assert [spec.n_subjects(d) for d in (1, 2, 3)] == [19, 13, 19]
    assert spec.speeds_mm_s == (12.0, 20.0, 40.0)
    assert PAPER_SPLITS == {19: (12, 3, 4), 13: (7, 2, 4)}
    assert all(sum(paper.SPLITS[d]) == paper.table_i(d).subjects for d in paper.SPLITS)
    rule = paper.SETPOINT_RULE
    assert protocol.optimal_setpoint_n(rule.bmi_threshold - 0.1) == rule.low_n == 10.0
    assert protocol.optimal_setpoint_n(rule.bmi_threshold) == rule.high_n == 15.0
    assert paper.OVERLAP_THRESHOLD == CORRECT_IOU
    assert rule.text == "10 N below BMI 23, 15 N from 23"
    figure = ForceFigureConfig()
    assert figure.setpoints_n == paper.table_i(2).setpoints_n and figure.speed_mm_s == rule.optimal_speed_mm_s
    with pytest.raises(KeyError, match="dataset 4"):
        paper.table_i(4)


def test_readme_states_the_paper_module_numbers() -> None:
    text = " ".join(README.read_text().split())
    f = paper.FACETS
    assert (
        f"beside the paper's {f.within}/{f.n} within {f.within_mean_mm:.2f} ± {f.within_std_mm:.2f} mm and "
        f"{f.beyond_text}" in text
    )

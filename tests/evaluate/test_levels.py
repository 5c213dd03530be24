"""Level scoring and Table IV on hand-built label and prediction sequences."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spinefuse.errors import SchemaError
from spinefuse.evaluate import (
    PAPER_TABLE_IV,
    LevelScore,
    SessionScores,
    extra_levels,
    score_levels,
    score_session,
    table_iv,
)
from spinefuse.evaluate.levels import abstained_scores, scores_from_dict
from spinefuse.io.session import Labels, LevelSegment
from spinefuse.levels.scheme import (
    BACKGROUND,
    GAP,
    LEVEL_CLASSES,
    N_CLASSES,
    cell_edges_mm,
    classes_to_labels,
    labels_to_classes,
    predicted_levels,
)


def labels(*levels: tuple[str, float, float]) -> Labels:
    return Labels(levels=tuple(LevelSegment(n, start_mm=a, end_mm=b) for n, a, b in levels))


def grid(n: int, step: float = 1.0) -> np.ndarray:
    return step * np.arange(n, dtype=np.float64)


def run(n: int, *spans: tuple[int, int, int]) -> np.ndarray:
    """n samples of background, with class c on samples [a, b) for each (c, a, b)."""
    out = np.full(n, BACKGROUND, dtype=np.int64)
    for c, a, b in spans:
        out[a:b] = c
    return out


def test_scheme() -> None:
    assert (BACKGROUND, GAP, N_CLASSES) == (0, 6, 7)
    assert LEVEL_CLASSES == {"L5": 1, "L4": 2, "L3": 3, "L2": 4, "L1": 5}


def test_labels_to_classes_three_levels() -> None:
    # out of order in the tuple, and an S1 label (not a lumbar level: background)
    lab = labels(("L4", 8.0, 11.0), ("S1", 0.0, 2.0), ("L5", 3.0, 6.0), ("L3", 13.0, 15.5))
    out = labels_to_classes(lab, grid(20))
    assert out.dtype == np.int64
    np.testing.assert_array_equal(out, [0, 0, 0, 1, 1, 1, 6, 6, 2, 2, 2, 6, 6, 3, 3, 3, 0, 0, 0, 0])
    assert np.all(labels_to_classes(Labels(), grid(5)) == BACKGROUND)


def test_labels_to_classes_half_open_extent() -> None:
    out = labels_to_classes(labels(("L5", 10.0, 20.0)), grid(30))
    assert out[9] == BACKGROUND and out[10] == 1 and out[19] == 1 and out[20] == BACKGROUND
    # 0.5 mm grid: 5.25 ≤ x < 10.25 → x = 5.5 … 10.0, samples 11 … 20
    out = labels_to_classes(labels(("L5", 5.25, 10.25)), grid(40, 0.5))
    np.testing.assert_array_equal(np.flatnonzero(out == 1), np.arange(11, 21))


@pytest.mark.parametrize(
    ("lab", "match"),
    [
        (labels(("L5", 0.0, 10.0), ("L4", 9.0, 20.0)), "overlap"),
        (labels(("L5", 0.0, 10.0), ("L5", 12.0, 20.0)), "more than once"),
        (labels(("L5", 10.0, 10.0)), "must exceed"),
        (labels(("C7", 0.0, 10.0)), "unknown level"),
        (Labels(levels=(LevelSegment("L5", start_ns=0, end_ns=10),)), "mm extents"),
    ],
)
def test_bad_labels(lab: Labels, match: str) -> None:
    with pytest.raises(SchemaError, match=match):
        labels_to_classes(lab, grid(30))


def test_bad_grid() -> None:
    with pytest.raises(ValueError, match="increasing"):
        labels_to_classes(Labels(), [0.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="grid positions"):
        score_levels([0, 0], grid(3), Labels())


def test_cell_edges() -> None:
    np.testing.assert_allclose(cell_edges_mm(grid(3)), [-0.5, 0.5, 1.5, 2.5])
    np.testing.assert_allclose(cell_edges_mm(grid(3, 0.5)), [-0.25, 0.25, 0.75, 1.25])


def test_exact_prediction_and_round_trip() -> None:
    lab = labels(("L5", 9.5, 19.5), ("L4", 24.5, 34.5), ("L3", 39.5, 49.5))
    x = grid(60)
    target = labels_to_classes(lab, x)
    scores = score_levels(target, x, lab)
    assert [s.level for s in scores] == ["L5", "L4", "L3"]
    for s in scores:
        assert s.iou == 1.0 and s.correct and s.distance_mm == 0.0 and s.n_runs == 1
        assert s.predicted_mm == s.labelled_mm
    back = classes_to_labels(target, x)
    assert back.levels == lab.levels


def test_iou_exactly_half_is_not_correct() -> None:
    lab = labels(("L5", 9.5, 19.5))  # samples 10 … 19
    s = score_levels(run(30, (1, 10, 15)), grid(30), lab)[0]
    assert s.iou == 0.5 and not s.correct
    # 5 samples inside of 10: the strict "exceeds 0.5"
    assert s.distance_mm == pytest.approx(2.5)


def test_iou_just_above_half_is_correct() -> None:
    lab = labels(("L5", 49.5, 149.5))  # 100 samples: 50 … 149
    s = score_levels(run(200, (1, 50, 101)), grid(200), lab)[0]
    assert s.iou == pytest.approx(0.51) and s.correct


def test_off_by_one_end() -> None:
    lab = labels(("L5", 10.0, 20.0))  # samples 10 … 19 (x = 20 is outside: the end is exclusive)
    # prediction one sample late: samples 11 … 20 → IoU 9 / 11
    s = score_levels(run(30, (1, 11, 21)), grid(30), lab)[0]
    assert s.iou == pytest.approx(9 / 11) and s.correct
    assert s.predicted_mm == (10.5, 20.5)
    assert s.distance_mm == pytest.approx(0.5)  # centre 15.5 vs 15.0
    # one sample longer at the end: samples 10 … 20 → IoU 10 / 11
    s = score_levels(run(30, (1, 10, 21)), grid(30), lab)[0]
    assert s.iou == pytest.approx(10 / 11)


def test_distance_on_1mm_and_half_mm_grids() -> None:
    # 1 mm: labelled [9.5, 19.5) = samples 10 … 19; predicted samples 12 … 21 = [11.5, 21.5)
    s = score_levels(run(40, (1, 12, 22)), grid(40), labels(("L5", 9.5, 19.5)))[0]
    assert s.predicted_mm == (11.5, 21.5)
    assert s.distance_mm == pytest.approx(2.0)
    assert s.iou == pytest.approx(8 / 12)
    # 0.5 mm: labelled [5.25, 10.25) = samples 11 … 20; predicted samples 13 … 22 = [6.25, 11.25)
    s = score_levels(run(40, (1, 13, 23)), grid(40, 0.5), labels(("L5", 5.25, 10.25)))[0]
    assert s.predicted_mm == pytest.approx((6.25, 11.25))
    assert s.distance_mm == pytest.approx(1.0)  # centre 8.75 vs 7.75
    assert s.iou == pytest.approx(8 / 12) and s.correct


def test_split_level_uses_longest_run() -> None:
    lab = labels(("L4", 9.5, 19.5))  # samples 10 … 19
    # L4 predicted on 10 … 13 (4 samples) and 15 … 21 (7 samples), a gap sample between
    pred = run(40, (2, 10, 14), (GAP, 14, 15), (2, 15, 22))
    s = score_levels(pred, grid(40), lab)[0]
    assert s.n_runs == 2
    assert s.predicted_mm == (14.5, 21.5)
    # run 15 … 21 against 10 … 19: 5 shared of 12 samples
    assert s.iou == pytest.approx(5 / 12) and not s.correct
    assert s.distance_mm == pytest.approx(3.5)  # centre 18.0 vs 14.5
    # merging runs shorter than 2 samples first joins the split (the gap sample sits between two L4 runs)
    s = score_levels(pred, grid(40), lab, min_length=2)[0]
    assert s.n_runs == 1 and s.predicted_mm == (9.5, 21.5) and s.iou == pytest.approx(10 / 12)


def test_equal_runs_take_the_earliest() -> None:
    found = predicted_levels(run(20, (3, 2, 5), (3, 10, 13)), grid(20))
    assert found["L3"].start == 2 and found["L3"].n_runs == 2


def test_missing_and_extra_levels() -> None:
    lab = labels(("L5", 9.5, 19.5), ("L4", 24.5, 34.5), ("L3", 39.5, 49.5))
    pred = run(70, (1, 10, 20), (2, 25, 35), (4, 55, 60))  # no L3, an unlabelled L2
    scores = score_levels(pred, grid(70), lab)
    l3 = scores[2]
    assert l3 == LevelScore("L3", (39.5, 49.5), None, 0.0, False, None, 0)
    assert [s.correct for s in scores] == [True, True, False]
    extra = extra_levels(pred, grid(70), lab)
    assert [(e.level, e.start_mm, e.end_mm) for e in extra] == [("L2", 54.5, 59.5)]
    ss = score_session(pred, grid(70), lab, session="s1")
    assert ss.n_correct == 2 and ss.n_levels == 3
    assert ss.mean_distance_mm == 0.0
    assert [e.level for e in ss.extra_levels] == ["L2"]


def test_session_scores_on_a_worked_example() -> None:
    # true [0,0,1,1,1,6,6,2,2,0] from labels L5 [2, 5), L4 [7, 9) on a 1 mm grid
    lab = labels(("L5", 2.0, 5.0), ("L4", 7.0, 9.0))
    x = grid(10)
    np.testing.assert_array_equal(labels_to_classes(lab, x), [0, 0, 1, 1, 1, 6, 6, 2, 2, 0])
    pred = [0, 1, 1, 1, 6, 6, 6, 2, 0, 0]
    ss = score_session(pred, x, lab)
    # L5: pred [1,4) vs true [2,5): IoU 2/4 = 0.5 → not correct (> 0.5 needed), yet F1@50 counts it (≥)
    # L4: pred [7,8) vs true [7,9): IoU 1/2 = 0.5 → not correct
    assert [s.iou for s in ss.levels] == [0.5, 0.5]
    assert ss.n_correct == 0
    # L5 predicted on samples 1 … 3 = [0.5, 3.5), centre 2.0; labelled [2, 5), centre 3.5
    assert ss.levels[0].distance_mm == pytest.approx(1.5)
    assert ss.frame_accuracy == pytest.approx(70.0)
    assert ss.f1 == {0.10: pytest.approx(100.0), 0.25: pytest.approx(100.0), 0.50: pytest.approx(100.0)}
    assert ss.edit == pytest.approx(100.0)
    d = ss.to_dict()
    json.dumps(d)
    assert d["f1"] == {"0.10": 100.0, "0.25": 100.0, "0.50": 100.0}
    assert d["levels"][1]["predicted_start_mm"] == 6.5


def _session(*levels: tuple[bool, float | None]) -> SessionScores:
    return SessionScores(
        levels=tuple(
            LevelScore(f"L{5 - i}", (0.0, 1.0), None if d is None else (0.0, 1.0), 0.9 if c else 0.1, c, d)
            for i, (c, d) in enumerate(levels)
        )
    )


def test_table_iv() -> None:
    rows = {
        "fusion": [_session((True, 1.0), (True, 2.0)), _session((True, 3.0), (True, 6.0))],
        "us": [_session((True, 2.0), (False, None)), _session((True, 4.0), (False, None))],
        "force": [_session((True, 1.0), (False, 3.0)), _session((True, 5.0), (False, None))],
        "cnn+state machine": [_session((False, None), (False, None))],
    }
    table = table_iv(rows)
    assert [r.method for r in table.rows] == ["force", "us", "fusion", "cnn+state machine"]
    force, us, fusion, other = table.rows
    assert (force.n_correct, force.n_levels, force.n_distances) == (2, 4, 3)
    assert force.distance_mean_mm == pytest.approx(3.0)
    assert force.distance_std_mm == pytest.approx(np.sqrt(8 / 3))  # population std of 1, 3, 5
    assert (us.n_correct, us.n_levels) == (2, 4) and us.distance_std_mm == pytest.approx(1.0)
    assert (fusion.n_correct, fusion.n_levels) == (4, 4) and fusion.distance_mean_mm == pytest.approx(3.0)
    assert other.distance_mean_mm is None and other.paper is None
    assert force.paper == PAPER_TABLE_IV["force"]
    assert table_iv(rows, ddof=1).rows[0].distance_std_mm == pytest.approx(2.0)

    md = table.to_markdown().splitlines()
    assert md[0].startswith("| Method | Correctly classified (paper) | Correctly classified (ours)")
    assert md[2] == "| Force | 18/20 | 2/4 | 5.97 ± 5.91 | 3.00 ± 1.63 | 0 / 1 / 1 | 0 |"
    assert md[3] == "| US | 16/20 | 2/4 | 3.22 ± 3.07 | 3.00 ± 1.00 | 0 / 0 / 2 | 0 |"
    assert md[4] == "| Fusion | 20/20 | 4/4 | 3.47 ± 2.78 | 3.00 ± 1.87 | 0 / 0 / 0 | 0 |"
    assert md[5] == "| cnn+state machine | – | 0/2 | – | – | 0 / 0 / 2 | 0 |"

    lines = table.to_csv().splitlines()
    assert lines[0].split(",")[:4] == ["method", "n_sessions", "n_correct", "n_levels"]
    assert lines[1] == "force,2,2,4,3,3.0,1.632993161855452,18,20,5.97,5.91,decoded,0,1,1,0"
    assert lines[4] == "cnn+state machine,1,0,2,0,,,,,,,decoded,0,0,2,0"
    json.dumps(table.to_dict())


def test_table_iv_lists_the_raw_argmax_after_each_decoded_row() -> None:
    decoded = {"fusion": [_session((True, 1.0), (True, 2.0))], "force": [_session((True, 1.0), (False, 3.0))]}
    raw = {"fusion": [_session((True, 1.0), (False, 8.0))], "force": [_session((False, 9.0), (False, None))]}
    table = table_iv(decoded, raw=raw)
    assert [(r.method, r.decoding, r.n_correct) for r in table.rows] == [
        ("force", "decoded", 1),
        ("force", "raw argmax", 0),
        ("fusion", "decoded", 2),
        ("fusion", "raw argmax", 1),
    ]
    md = table.to_markdown().splitlines()
    assert md[3] == "| Force (raw argmax) | 18/20 | 0/2 | 5.97 ± 5.91 | 9.00 ± 0.00 | 0 / 1 / 1 | 0 |"
    assert md[5] == "| Fusion (raw argmax) | 20/20 | 1/2 | 3.47 ± 2.78 | 4.50 ± 3.50 | 0 / 1 / 0 | 0 |"
    assert table.to_csv().splitlines()[2].endswith(",raw argmax,0,1,1,0")
    assert table.to_dict()["rows"][1]["decoding"] == "raw argmax"


def test_table_iv_from_scored_sessions() -> None:
    lab = labels(("L5", 9.5, 19.5), ("L4", 24.5, 34.5))
    x = grid(50)
    perfect = score_session(labels_to_classes(lab, x), x, lab)
    shifted = score_session(run(50, (1, 12, 22), (2, 25, 35)), x, lab)
    row = table_iv({"fusion": [perfect, shifted]}).rows[0]
    assert (row.n_correct, row.n_levels, row.n_distances) == (4, 4, 4)
    assert row.distance_mean_mm == pytest.approx(0.5)  # 0, 0, 2, 0


def test_an_abstained_level_that_overlaps_its_label_is_not_found() -> None:
    """The scoring rule: abstained is not found whatever the IoU; each labelled level has one status; a
    reported level that is not labelled is a false positive unless it was abstained too."""
    lab = labels(("L5", 10.0, 20.0), ("L4", 30.0, 40.0), ("L3", 50.0, 60.0), ("L2", 70.0, 80.0))
    # L5 exact, L4 exact but abstained, L3 shifted to IoU 2/18, L2 never predicted, L1 predicted unlabelled
    pred = run(100, (1, 10, 20), (2, 30, 40), (3, 58, 68), (5, 85, 95))
    scores = score_session(pred, grid(100), lab, session="s", abstained=["L4"])
    by = {s.level: s for s in scores.levels}
    assert by["L4"].iou == pytest.approx(1.0) and by["L4"].distance_mm == pytest.approx(0.5)
    assert not by["L4"].correct and by["L4"].abstained
    assert [s.status for s in scores.levels] == ["correct", "abstained", "wrong", "missed"]
    assert (scores.n_correct, scores.n_abstained, scores.n_wrong, scores.n_missed) == (1, 1, 1, 1)
    assert [p.level for p in scores.false_positives] == ["L1"] and scores.n_false_positives == 1
    assert score_session(pred, grid(100), lab, abstained=["L4", "L1"]).n_false_positives == 0
    assert score_session(pred, grid(100), lab).n_correct == 2  # without abstention L4 counts

    doc = json.loads(json.dumps(scores.to_dict()))
    assert (doc["n_correct"], doc["n_abstained"], doc["n_wrong"], doc["n_missed"]) == (1, 1, 1, 1)
    assert doc["n_false_positives"] == 1 and doc["abstained"] == ["L4"]
    assert [lv["status"] for lv in doc["levels"]] == ["correct", "abstained", "wrong", "missed"]
    back = scores_from_dict(doc)
    assert [s.status for s in back.levels] == [s.status for s in scores.levels]
    assert back.n_false_positives == 1 and back.abstained == frozenset({"L4"})

    row = table_iv({"fusion": [scores, scores]}).rows[0]
    counts = (row.n_correct, row.n_abstained, row.n_wrong, row.n_missed, row.n_false_positives)
    assert counts == (2, 2, 2, 2, 2)
    assert row.n_levels == 8
    assert "| 2 / 2 / 2 | 2 |" in table_iv({"fusion": [scores, scores]}).to_markdown()


def test_a_method_that_abstained_as_a_whole_has_every_level_abstained() -> None:
    lab = labels(("L5", 10.0, 20.0), ("L4", 30.0, 40.0))
    scores = abstained_scores(lab, "s")
    assert [s.status for s in scores.levels] == ["abstained", "abstained"]
    assert (scores.n_correct, scores.n_levels, scores.n_false_positives) == (0, 2, 0)
    assert table_iv({"us": [scores]}).rows[0].n_abstained == 2

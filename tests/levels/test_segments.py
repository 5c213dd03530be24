"""Segments of class sequences and the MS-TCN metrics, against numbers worked out by hand."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from spinefuse.levels.segments import (
    OVERLAPS,
    Segment,
    SegmentCounts,
    edit_score,
    f1_at_k,
    frame_accuracy,
    levenshtein,
    segment_counts,
    segments_from_classes,
    segments_to_classes,
    smooth_classes,
    sum_counts,
)

TRUE = [0, 0, 1, 1, 1, 6, 6, 2, 2, 0]
PRED = [0, 1, 1, 1, 6, 6, 6, 2, 0, 0]
BG = (0, 6)


def test_exact_segments() -> None:
    assert segments_from_classes(TRUE) == [
        Segment(0, 0, 2),
        Segment(1, 2, 5),
        Segment(6, 5, 7),
        Segment(2, 7, 9),
        Segment(0, 9, 10),
    ]
    assert segments_from_classes(np.array([3])) == [Segment(3, 0, 1)]
    assert segments_from_classes([]) == []
    assert Segment(1, 2, 5).length == 3


def test_segments_round_trip() -> None:
    classes = np.array(TRUE)
    out = segments_to_classes(segments_from_classes(classes))
    assert out.dtype == np.int64
    np.testing.assert_array_equal(out, classes)
    with pytest.raises(ValueError, match="contiguous"):
        segments_to_classes([Segment(0, 0, 2), Segment(1, 3, 4)])


def test_rejects_bad_sequences() -> None:
    with pytest.raises(ValueError, match="1D"):
        segments_from_classes(np.zeros((2, 2), dtype=int))
    with pytest.raises(ValueError, match="integer"):
        segments_from_classes([0.5, 1.0])
    assert segments_from_classes(np.array([1.0, 1.0, 2.0])) == [Segment(1, 0, 2), Segment(2, 2, 3)]


@pytest.mark.parametrize(
    ("classes", "min_length", "expected"),
    [
        # neighbours of the short run agree: the three become one
        ([0, 0, 0, 1, 0, 0, 0], 2, [Segment(0, 0, 7)]),
        # joins the longer neighbour
        ([0, 0, 0, 1, 2, 2], 2, [Segment(0, 0, 4), Segment(2, 4, 6)]),
        # equal neighbours: joins the preceding one
        ([0, 0, 1, 2, 2], 2, [Segment(0, 0, 3), Segment(2, 3, 5)]),
        # at the end of the sequence: joins its only neighbour
        ([0, 0, 0, 1], 2, [Segment(0, 0, 4)]),
        ([1, 0, 0, 0], 2, [Segment(0, 0, 4)]),
        # shortest first, earliest on ties: "1" joins "2" (its only neighbour), which is then long enough
        ([1, 2, 3, 3, 3], 2, [Segment(2, 0, 2), Segment(3, 2, 5)]),
        # cascade: 0|1 → 1[0,2); 0[2,3) between two 1s → 1[0,4); the last 0 joins it
        ([0, 1, 0, 1, 0], 2, [Segment(1, 0, 5)]),
        # a single run is kept whatever its length
        ([5], 3, [Segment(5, 0, 1)]),
        # min_length 1 keeps everything
        ([0, 1, 0], 1, [Segment(0, 0, 1), Segment(1, 1, 2), Segment(0, 2, 3)]),
    ],
)
def test_min_length_merge(classes: list[int], min_length: int, expected: list[Segment]) -> None:
    assert segments_from_classes(classes, min_length=min_length) == expected


def test_smooth_classes() -> None:
    np.testing.assert_array_equal(smooth_classes([0, 0, 0, 1, 2, 2], 2), [0, 0, 0, 0, 2, 2])
    np.testing.assert_array_equal(smooth_classes(TRUE, 1), TRUE)


def test_min_length_long_noisy_sequence_is_fast_and_respects_length() -> None:
    rng = np.random.default_rng(0)
    classes = rng.integers(0, 3, size=20_000)
    segs = segments_from_classes(classes, min_length=5)
    assert all(s.length >= 5 for s in segs)
    assert segs[0].start == 0 and segs[-1].end == classes.size
    assert all(a.end == b.start and a.label != b.label for a, b in pairwise(segs))


def test_frame_accuracy() -> None:
    # mismatches at samples 1 (0 vs 1), 4 (1 vs 6) and 8 (2 vs 0): 7 of 10
    assert frame_accuracy(PRED, TRUE) == pytest.approx(70.0)
    assert frame_accuracy(TRUE, TRUE) == 100.0
    with pytest.raises(ValueError, match="length"):
        frame_accuracy([0, 1], [0])
    with pytest.raises(ValueError, match="empty"):
        frame_accuracy([], [])


def test_f1_worked_example_iou_exactly_half_is_a_hit() -> None:
    # level segments (bg 0 and 6 left out):
    #   true: 1 [2,5), 2 [7,9)     pred: 1 [1,4), 2 [7,8)
    #   IoU(1): |[2,4)| / |[1,5)| = 2/4 = 0.5;  IoU(2): |[7,8)| / |[7,9)| = 1/2 = 0.5
    for k in OVERLAPS:
        assert segment_counts(PRED, TRUE, k, BG) == SegmentCounts(2, 0, 0)
        assert f1_at_k(PRED, TRUE, k, BG) == pytest.approx(100.0)
    # the reference tests IoU >= k: just above 0.5 both become false positives and both truths are missed
    assert segment_counts(PRED, TRUE, 0.51, BG) == SegmentCounts(0, 2, 2)
    assert f1_at_k(PRED, TRUE, 0.51, BG) == 0.0
    assert edit_score(PRED, TRUE, BG) == pytest.approx(100.0)


def test_f1_split_prediction() -> None:
    true = [1, 1, 1, 1, 0, 0, 2, 2, 2, 2, 0, 3, 3, 3]
    pred = [1, 1, 0, 1, 1, 0, 2, 2, 2, 2, 2, 2, 0, 0]
    # true A=1[0,4), B=2[6,10), C=3[11,14); pred p1=1[0,2), p2=1[3,5), p3=2[6,12)
    # IoU p1-A = 2/4 = 0.5; p2-A = 1/5 = 0.2; p3-B = 4/6 = 0.667
    for k in (0.10, 0.25, 0.50):
        # p1 TP, p2 FP (its best, A, is taken), p3 TP; C missed → P = R = 2/3
        assert segment_counts(pred, true, k, (0,)) == SegmentCounts(2, 1, 1)
        assert f1_at_k(pred, true, k, (0,)) == pytest.approx(200.0 / 3.0)
    assert segment_counts(pred, true, 0.6, (0,)) == SegmentCounts(1, 2, 2)
    assert f1_at_k(pred, true, 0.6, (0,)) == pytest.approx(100.0 / 3.0)
    assert f1_at_k(pred, true, 0.7, (0,)) == 0.0
    # label sequences: pred [1, 1, 2] vs true [1, 2, 3]: 2 edits of 3 → 33.3
    assert edit_score(pred, true, (0,)) == pytest.approx(100.0 / 3.0)


def test_f1_best_match_already_taken_is_a_false_positive() -> None:
    true = [1, 1, 1, 1, 1, 1, 0, 0, 1, 1]
    pred = [1, 1, 0, 1, 1, 1, 1, 1, 1, 0]
    # true A=1[0,6), B=1[8,10); pred p1=1[0,2) (IoU A 2/6), p2=1[3,9) (IoU A 3/9 = 0.333, IoU B 1/7 = 0.143)
    # p1 takes A; p2's best is A, already taken → FP, even though B would pass 0.10 (reference semantics)
    assert segment_counts(pred, true, 0.10, (0,)) == SegmentCounts(1, 1, 1)
    assert f1_at_k(pred, true, 0.10, (0,)) == pytest.approx(50.0)


def test_f1_labels_must_match_and_bg_is_excluded() -> None:
    true = [0, 1, 1, 1, 0]
    pred = [0, 2, 2, 2, 0]
    assert segment_counts(pred, true, 0.1, (0,)) == SegmentCounts(0, 1, 1)
    # a background-like class is not a segment: gap runs neither help nor hurt
    assert segment_counts([6, 1, 1, 1, 6], true, 0.1, (0, 6)) == SegmentCounts(1, 0, 0)
    assert segment_counts([6, 1, 1, 1, 6], true, 0.1, (0,)) == SegmentCounts(1, 2, 0)
    # no segments at all
    assert f1_at_k([0, 0], [0, 0], 0.5, (0,)) == 0.0
    assert edit_score([0, 0], [0, 0], (0,)) == 100.0
    with pytest.raises(ValueError, match="overlap"):
        f1_at_k(pred, true, 0.0, (0,))


def test_edit_score_and_levenshtein() -> None:
    assert levenshtein([1, 1, 2], [1, 2, 3]) == 2
    assert levenshtein([], [1, 2]) == 2
    assert levenshtein([1, 2, 3], [1, 2, 3]) == 0
    assert levenshtein([1, 3], [1, 2, 3]) == 1
    # pred labels [1, 2] vs true [1, 2, 3]: one insertion over 3 → 66.7
    assert edit_score([1, 1, 0, 2, 2, 0], [1, 0, 2, 0, 3, 3], (0,)) == pytest.approx(200.0 / 3.0)


def test_counts() -> None:
    c = SegmentCounts(2, 1, 1)
    assert c.precision == pytest.approx(2 / 3) and c.recall == pytest.approx(2 / 3)
    assert sum_counts([SegmentCounts(1, 0, 1), SegmentCounts(1, 2, 0)]) == SegmentCounts(2, 2, 1)
    assert SegmentCounts(0, 0, 0).f1 == 0.0
    # cohort F1 from summed counts: P = 2/4, R = 2/3 → F1 = 4/7
    assert sum_counts([SegmentCounts(1, 0, 1), SegmentCounts(1, 2, 0)]).f1 == pytest.approx(400.0 / 7.0)

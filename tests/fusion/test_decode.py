"""Constrained decoding: invalid argmax sequences become the anatomical order, with exact boundaries."""

from __future__ import annotations

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.fusion.decode import (
    CHAIN,
    CHAIN_NAMES,
    DEFAULT_DURATIONS,
    DecodeConfig,
    Durations,
    LengthStats,
    class_priors,
    decode_levels,
    learn_durations,
)
from spinefuse.io import Labels, LevelSegment
from spinefuse.levels.scheme import BACKGROUND, GAP, predicted_levels
from spinefuse.levels.segments import Segment, segments_from_classes

L5, L4, L3, L2, L1 = 1, 2, 3, 4, 5
SHORT = Durations(LengthStats(8.0, 10.0, 1), LengthStats(8.0, 10.0, 1), "test")
"""Levels and gaps at least 4 samples long (min_fraction 0.5 × 8 mm on a 1 mm grid), typically 10."""


def _probs(runs: list[tuple[int, int]], p: float = 0.8) -> np.ndarray:
    """Probabilities whose argmax is the given (class, length) runs: p on that class, the rest shared."""
    classes = np.concatenate([np.full(n, c) for c, n in runs])
    out = np.full((7, classes.size), (1.0 - p) / 6.0)
    out[classes, np.arange(classes.size)] = p
    return out


def _segments(classes: np.ndarray) -> list[tuple[int, int, int]]:
    return [(s.label, s.start, s.end) for s in segments_from_classes(classes)]


def test_chain_is_the_scan_order() -> None:
    assert CHAIN == (BACKGROUND, L5, GAP, L4, GAP, L3, GAP, L2, GAP, L1, BACKGROUND)
    assert CHAIN_NAMES[0] == "before" and CHAIN_NAMES[3] == "L4" and CHAIN_NAMES[-1] == "after"


def test_invalid_argmax_becomes_the_valid_order_with_exact_boundaries() -> None:
    # argmax: a 2-sample L4 before L5, L5, a stray 2-sample L5 inside the L5-L4 gap (L5 twice),
    # L4, L3 with an L2 sample inside it (L3 and L2 overlap), L2, L1, background
    runs = [
        (BACKGROUND, 6), (L4, 2), (BACKGROUND, 4),
        (L5, 10), (GAP, 4), (L5, 2), (GAP, 4),
        (L4, 10), (GAP, 10),
        (L3, 5), (L2, 1), (L3, 4), (GAP, 10),
        (L2, 10), (GAP, 10),
        (L1, 10), (BACKGROUND, 8),
    ]  # fmt: skip
    probs = _probs(runs)
    x = np.arange(probs.shape[1], dtype=np.float64)
    raw = np.asarray(probs.argmax(axis=0))
    raw_found = predicted_levels(raw, x)
    assert raw_found["L5"].n_runs == 2 and raw_found["L4"].n_runs == 2 and raw_found["L3"].n_runs == 2
    decoded = decode_levels(probs, x, durations=SHORT)
    assert _segments(decoded.classes) == [
        (BACKGROUND, 0, 12),
        (L5, 12, 22),
        (GAP, 22, 32),
        (L4, 32, 42),
        (GAP, 42, 52),
        (L3, 52, 62),
        (GAP, 62, 72),
        (L2, 72, 82),
        (GAP, 82, 92),
        (L1, 92, 102),
        (BACKGROUND, 102, 110),
    ]
    assert decoded.chain.tolist() == sorted(decoded.chain.tolist())  # only stays and advances
    found = predicted_levels(decoded.classes, x)
    assert all(p.n_runs == 1 for p in found.values()) and list(found) == ["L5", "L4", "L3", "L2", "L1"]


def test_a_level_predicted_before_its_caudal_neighbour_is_put_in_order() -> None:
    # argmax names L4 first and L5 second: the order forces a valid relabelling (each level once, L5 first)
    probs = _probs([(BACKGROUND, 10), (L4, 10), (GAP, 10), (L5, 10), (GAP, 10), (L3, 10)])
    x = np.arange(probs.shape[1], dtype=np.float64)
    classes = decode_levels(probs, x, durations=SHORT).classes
    segs = [s for s in segments_from_classes(classes) if s.label not in (BACKGROUND, GAP)]
    labels = [s.label for s in segs]
    assert labels == sorted(labels) and len(set(labels)) == len(labels)
    assert segs[-1] == Segment(L3, 50, 60)


def test_partial_scan_starting_in_l4() -> None:
    probs = _probs([(L4, 7), (GAP, 12), (L3, 11), (GAP, 9), (L2, 10), (GAP, 3)])
    x = 100.0 + np.arange(probs.shape[1], dtype=np.float64)  # a grid that does not start at 0
    decoded = decode_levels(probs, x, durations=SHORT)
    assert _segments(decoded.classes) == [(L4, 0, 7), (GAP, 7, 19), (L3, 19, 30), (GAP, 30, 39), (L2, 39, 49),
                                          (GAP, 49, 52)]  # fmt: skip
    assert CHAIN_NAMES[int(decoded.chain[0])] == "L4"


def test_minimum_duration_removes_a_blip_and_scales_with_the_grid_step() -> None:
    # a 2-sample L5 between background and a full L5 run: too short for a run of its own
    probs = _probs([(BACKGROUND, 10), (L5, 2), (BACKGROUND, 4), (L5, 10), (GAP, 10)])
    x = np.arange(probs.shape[1], dtype=np.float64)
    assert _segments(decode_levels(probs, x, durations=SHORT).classes) == [
        (BACKGROUND, 0, 16), (L5, 16, 26), (GAP, 26, 36)
    ]  # fmt: skip
    # a lone 3-sample L5: on the 1 mm grid it is stretched to the 4-sample minimum; on a 4 mm grid the
    # same 8 mm minimum is 1 sample and the run stays as the network gave it
    lone = _probs([(BACKGROUND, 10), (L5, 3), (GAP, 10)])
    fine = [s for s in segments_from_classes(decode_levels(lone, x[:23], durations=SHORT).classes)]
    l5 = next(s for s in fine if s.label == L5)
    assert l5.length == 4 and l5.start <= 10 and l5.end >= 13
    coarse = decode_levels(lone, 4.0 * x[:23], durations=SHORT).classes
    assert _segments(coarse) == [(BACKGROUND, 0, 10), (L5, 10, 13), (GAP, 13, 23)]


def test_priors_turn_posteriors_into_scaled_likelihoods() -> None:
    # one ambiguous sample between L5 and the gap: a rare L5 (low prior) gets the benefit of the doubt
    probs = _probs([(BACKGROUND, 5), (L5, 10), (GAP, 10)])
    probs[:, 15] = 0.0
    probs[L5, 15], probs[GAP, 15] = 0.45, 0.55
    x = np.arange(probs.shape[1], dtype=np.float64)
    flat = decode_levels(probs, x, durations=SHORT).classes
    priors = np.array([0.3, 0.05, 0.05, 0.05, 0.05, 0.05, 0.45])
    scaled = decode_levels(probs, x, durations=SHORT, priors=priors).classes
    assert flat[15] == GAP and scaled[15] == L5
    off = decode_levels(probs, x, durations=SHORT, priors=priors, config=DecodeConfig.preset("posteriors"))
    assert off.classes[15] == GAP


def test_invalid_samples_carry_no_evidence() -> None:
    probs = _probs([(BACKGROUND, 5), (L5, 10), (GAP, 10)])
    probs[:, 8:10] = 0.0
    probs[L1, 8:10] = 1.0  # garbage where the signal was missing
    x = np.arange(probs.shape[1], dtype=np.float64)
    valid = np.ones(probs.shape[1], dtype=bool)
    valid[8:10] = False
    assert _segments(decode_levels(probs, x, durations=SHORT, valid=valid).classes) == [
        (BACKGROUND, 0, 5), (L5, 5, 15), (GAP, 15, 25)
    ]  # fmt: skip


def test_durations_are_learned_from_labels() -> None:
    def labels(start: float) -> Labels:
        return Labels(
            levels=tuple(
                LevelSegment(name, start + 35.0 * k, start + 35.0 * k + 18.0 + k)
                for k, name in enumerate(("L5", "L4", "L3", "L2", "L1"))
            )
        )

    d = learn_durations([labels(30.0), labels(40.0)])
    assert d.level.n == 10 and d.gap.n == 8
    assert d.level.typical_mm == pytest.approx(20.0) and d.gap.typical_mm == pytest.approx(15.5)
    assert d.level.low_mm == pytest.approx(np.percentile([18, 19, 20, 21, 22] * 2, 5))
    assert Durations.from_dict(d.to_dict()) == d
    assert Durations.from_dict(None) == DEFAULT_DURATIONS
    with pytest.raises(ConfigError, match="unusable duration"):
        Durations.from_dict({"level_mm": {"low": 1}})
    # no labelled neighbours: the gap statistics fall back to the default
    lone = learn_durations([Labels(levels=(LevelSegment("L3", 10.0, 30.0),))])
    assert lone.level == LengthStats(20.0, 20.0, 1) and lone.gap == DEFAULT_DURATIONS.gap


def test_class_priors_count_labelled_samples() -> None:
    priors = class_priors([np.array([0, 0, 1, 6, -100]), np.array([6, 6])])
    counts = np.array([2, 1, 0, 0, 0, 0, 3]) + 1
    np.testing.assert_allclose(priors, counts / counts.sum())


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="7×T"):
        decode_levels(np.ones((3, 4)), np.arange(4.0))
    with pytest.raises(ValueError, match="grid positions"):
        decode_levels(np.ones((7, 4)) / 7, np.arange(5.0))
    with pytest.raises(ConfigError, match="unknown decoding preset"):
        DecodeConfig.preset("greedy")

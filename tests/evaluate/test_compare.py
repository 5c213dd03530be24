"""Paired per-level comparison: ties are ties, a one-sided split is significant, the interval follows."""

from __future__ import annotations

import math

import pytest

from spinefuse.evaluate.compare import CompareConfig, compare_methods, fusion_claim, sign_test_p
from spinefuse.evaluate.levels import LevelScore, SessionScores

LEVELS = ("L5", "L4", "L3", "L2", "L1")


def _scores(correct: dict[str, list[bool]]) -> list[SessionScores]:
    """Session id → per-level correctness (5 levels each)."""
    return [
        SessionScores(
            levels=tuple(
                LevelScore(level, (10.0 * k, 10.0 * k + 8), None, 0.9 if ok else 0.0, ok, None)
                for k, (level, ok) in enumerate(zip(LEVELS, flags, strict=True))
            ),
            session=session,
        )
        for session, flags in correct.items()
    ]


def _sessions(n: int, value: bool) -> dict[str, list[bool]]:
    return {f"S{k}": [value] * 5 for k in range(n)}


def test_identical_results_are_a_tie_even_at_the_ceiling() -> None:
    perfect = _scores(_sessions(4, True))
    result = compare_methods(perfect, perfect, names=("Fusion", "US"))
    assert result.verdict == "tie"
    assert (result.a_correct, result.b_correct, result.a_only, result.b_only) == (20, 20, 0, 0)
    assert result.p_value == 1.0 and result.ci_low == 0.0 and result.ci_high == 0.0
    assert "tie" in result.sentence() and "identical per-level results" in result.sentence()
    comparisons, conclusion = fusion_claim({"Fusion": perfect, "Force": perfect, "US": perfect})
    assert [c.verdict for c in comparisons] == ["tie", "tie"]
    assert "cannot tell the methods apart" in conclusion


def test_eight_levels_better_and_none_worse_is_significant() -> None:
    # 4 sessions × 5 levels; B misses 8 levels that A gets, A misses nothing B gets
    a = _sessions(4, True)
    b = {"S0": [False] * 5, "S1": [False, False, False, True, True], "S2": [True] * 5, "S3": [True] * 5}
    result = compare_methods(
        _scores(a), _scores(b), names=("Fusion", "Force"), config=CompareConfig(unit="level")
    )
    assert (result.a_only, result.b_only, result.difference) == (8, 0, 8)
    assert result.p_value == pytest.approx(2 * 0.5**8)
    assert result.verdict == "better"
    assert result.ci_low > 0 and result.ci_high <= 20
    assert "significantly better" in result.sentence()
    # the reverse comparison is "worse", with the mirrored interval
    reverse = compare_methods(_scores(b), _scores(a), config=CompareConfig(unit="level"))
    assert reverse.verdict == "worse"
    assert (reverse.ci_low, reverse.ci_high) == (-result.ci_high, -result.ci_low)


def test_a_small_split_is_not_significant_and_equal_counts_tie() -> None:
    a = _scores({"S0": [True] * 5, "S1": [True] * 5})
    b = _scores({"S0": [False, True, True, True, True], "S1": [True] * 5})
    one = compare_methods(a, b, config=CompareConfig(unit="level"))
    assert one.verdict == "no significant difference" and one.p_value == 1.0
    swapped = _scores({"S0": [False, True, True, True, True], "S1": [True, True, True, True, False]})
    other = _scores({"S0": [True, True, True, True, True], "S1": [True, True, True, False, False]})
    tie = compare_methods(swapped, other)
    assert tie.verdict == "tie" and tie.a_only == 1 and tie.b_only == 1


def test_subject_clusters_widen_the_interval() -> None:
    a = _scores(_sessions(4, True))
    b = _scores(
        {"S0": [False] * 5, "S1": [False, False, False, True, True], "S2": [True] * 5, "S3": [True] * 5}
    )
    subjects = {"S0": "P1", "S1": "P1", "S2": "P2", "S3": "P2"}
    by_subject = compare_methods(a, b, subjects=subjects, config=CompareConfig(unit="subject"))
    by_level = compare_methods(a, b, config=CompareConfig(unit="level"))
    assert by_subject.n_clusters == 2 and by_level.n_clusters == 20
    # two subjects: one with all 8 discordant levels, one with none; resampling can draw P2 twice
    assert by_subject.ci_low == 0.0 and by_subject.ci_high == 16.0
    assert by_subject.verdict == "no significant difference"
    again = compare_methods(a, b, subjects=subjects, config=CompareConfig(unit="subject"))
    assert (again.ci_low, again.ci_high) == (by_subject.ci_low, by_subject.ci_high)  # fixed seed


def test_sign_test_matches_the_binomial_tail() -> None:
    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(5, 5) == 1.0
    assert sign_test_p(9, 1) == pytest.approx(2 * (1 + 10) / 2**10)
    assert sign_test_p(1, 9) == sign_test_p(9, 1)
    assert sign_test_p(12, 3) == pytest.approx(2 * sum(math.comb(15, i) for i in range(4)) / 2**15)


def test_methods_scored_on_different_levels_are_refused() -> None:
    with pytest.raises(ValueError, match="different levels"):
        compare_methods(_scores(_sessions(2, True)), _scores(_sessions(3, True)))

"""Paired comparison over subjects: identical results tie, too few subjects give no verdict, the exact
sign-flip test and the bootstrap work on per-subject differences, and Holm adjusts a study's comparisons."""

from __future__ import annotations

import json
import math
from itertools import product

import pytest

from spinefuse.evaluate.compare import (
    CompareConfig,
    adjust_claims,
    adjust_holm,
    compare_methods,
    fusion_claim,
    holm,
    sign_flip_p,
    sign_test_p,
)
from spinefuse.evaluate.levels import LevelScore, SessionScores

LEVELS = ("L5", "L4", "L3", "L2", "L1")
MISS_ONE = [False, True, True, True, True]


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


def test_identical_results_are_a_tie_whatever_the_number_of_subjects() -> None:
    perfect = _scores(_sessions(2, True))
    result = compare_methods(perfect, perfect, names=("Fusion", "US"))
    assert result.verdict == "tie" and result.n_subjects == 2  # below min_subjects, still a tie
    assert (result.a_correct, result.b_correct, result.a_only, result.b_only) == (10, 10, 0, 0)
    assert result.p_value == 1.0 and result.p_sign == 1.0
    assert result.ci_low == 0.0 and result.ci_high == 0.0
    assert "tie" in result.sentence() and "identical per-level results" in result.sentence()
    comparisons, conclusion = fusion_claim({"Fusion": perfect, "Force": perfect, "US": perfect})
    assert [c.verdict for c in comparisons] == ["tie", "tie"]
    assert "cannot tell the methods apart" in conclusion


def test_six_subjects_each_one_level_better_give_the_exact_permutation_p() -> None:
    # every subject: A gets all 5 levels, B misses one -> d_s = +1 for all 6 subjects
    a = _scores(_sessions(6, True))
    b = _scores({f"S{k}": MISS_ONE for k in range(6)})
    result = compare_methods(a, b, names=("Fusion", "Force"))
    assert (result.n_subjects, result.subjects_a_better, result.subjects_b_better) == (6, 6, 0)
    assert result.subject_differences == {f"S{k}": 1 for k in range(6)}
    # only the all-plus and all-minus flips reach |Σ| = 6: 2 of 2^6
    assert result.p_value == pytest.approx(2 / 64) and result.p_method == "exact"
    assert result.p_sign == pytest.approx(2 / 64)
    assert (result.ci_low, result.ci_high) == (6.0, 6.0)  # every resample of the subjects sums to 6
    assert result.verdict == "better" and result.p_adjusted is None
    assert "significantly better" in result.sentence() and "p = 0.0312" in result.sentence()
    reverse = compare_methods(b, a)
    assert reverse.verdict == "worse" and reverse.p_value == result.p_value
    assert (reverse.ci_low, reverse.ci_high) == (-6.0, -6.0)


def test_the_permutation_test_weighs_subjects_by_their_difference() -> None:
    # d = (3, 1, -1, 2, 0, 1): the zero is left out; with |d| = {3, 1, 1, 2, 1} (sum 8), a flip has
    # |Σ| ≥ 6 when the flipped |d| sum to ≤ 1 or ≥ 7: {}, each of the three 1s, and their complements
    p, method = sign_flip_p([3, 1, -1, 2, 0, 1])
    assert p == pytest.approx(8 / 32) and method == "exact"
    brute = [
        sum(s * x for s, x in zip(signs, (3, 1, -1, 2, 1), strict=True))
        for signs in product((1, -1), repeat=5)
    ]
    assert sum(abs(t) >= 6 for t in brute) == 8
    a = _scores(
        {
            "S0": [True] * 5,
            "S1": [True] * 5,
            "S2": MISS_ONE,
            "S3": [True] * 5,
            "S4": [True] * 5,
            "S5": [True] * 5,
        }
    )
    b = _scores(
        {
            "S0": [False, False, False, True, True],
            "S1": MISS_ONE,
            "S2": [True] * 5,
            "S3": [False, False, True, True, True],
            "S4": [True] * 5,
            "S5": MISS_ONE,
        }
    )
    result = compare_methods(a, b)
    assert [result.subject_differences[f"S{k}"] for k in range(6)] == [3, 1, -1, 2, 0, 1]
    assert result.p_value == pytest.approx(0.25)
    assert result.p_sign == pytest.approx(sign_test_p(4, 1)) == pytest.approx(12 / 32)
    assert result.verdict == "no significant difference"
    assert "4 favour A, 1 favour B, 1 neither" in result.sentence()
    assert sign_flip_p([]) == (1.0, "exact") and sign_flip_p([0, 0]) == (1.0, "exact")


@pytest.mark.parametrize("n_subjects", [1, 2, 3, 4])
def test_fewer_than_five_subjects_give_no_verdict_however_large_the_difference(n_subjects: int) -> None:
    # every subject has 4 sessions: A gets all 20 levels, B none
    sessions = {f"P{s}-{k}": f"P{s}" for s in range(n_subjects) for k in range(4)}
    a = _scores({name: [True] * 5 for name in sessions})
    b = _scores({name: [False] * 5 for name in sessions})
    result = compare_methods(a, b, names=("Fusion", "US"), subjects=sessions)
    assert result.n_subjects == n_subjects and result.difference == 20 * n_subjects
    assert result.verdict == "insufficient data"
    noun = "subject" if n_subjects == 1 else "subjects"
    assert f"only {n_subjects} {noun}; at least 5 are needed for a verdict" in result.sentence()
    pairs, conclusion = fusion_claim({"Fusion": a, "Force": a, "US": b}, subjects=sessions)
    assert [p.verdict for p in pairs] == ["tie", "insufficient data"]
    assert "neither support nor refute" in conclusion and "at least 5" in conclusion


def test_levels_of_one_subject_are_not_independent() -> None:
    # 10 discordant levels, all in one subject's two sessions: significant if levels counted alone
    subjects = {"S0": "P1", "S1": "P1"}
    a = _scores(_sessions(2, True))
    b = _scores(_sessions(2, False))
    assert sign_test_p(10, 0) < 0.002  # what the old per-level test said
    one = compare_methods(a, b, subjects=subjects, config=CompareConfig(min_subjects=1))
    assert (one.n_subjects, one.a_only, one.b_only) == (1, 10, 0)
    assert one.p_value == 1.0 and one.p_sign == 1.0  # one subject: both flips reach |Σ| = 10
    assert one.verdict == "no significant difference"
    assert compare_methods(a, b, subjects=subjects).verdict == "insufficient data"
    # without the mapping each session is its own subject
    assert compare_methods(a, b).n_subjects == 2


def test_equal_counts_from_different_levels_are_not_a_tie() -> None:
    swapped = _scores({f"S{k}": MISS_ONE if k % 2 else [True] * 5 for k in range(6)})
    other = _scores({f"S{k}": [True] * 5 if k % 2 else MISS_ONE for k in range(6)})
    result = compare_methods(swapped, other)
    assert result.difference == 0 and (result.a_only, result.b_only) == (3, 3)
    assert result.verdict == "no significant difference" and result.p_value == 1.0
    few = compare_methods(swapped[:2], other[:2])
    assert few.verdict == "insufficient data"


def test_the_bootstrap_resamples_subjects() -> None:
    # 5 subjects with two sessions each; only P0 differs, by 5 levels (both of its sessions)
    subjects = {f"S{k}": f"P{k // 2}" for k in range(10)}
    a = _scores(_sessions(10, True))
    b = _scores(
        {f"S{k}": [False, False, False, True, True] if k in (0, 1) else [True] * 5 for k in range(10)}
    )
    # P0: sessions S0 and S1 each 3 levels worse -> d = 6; the others 0
    result = compare_methods(a, b, subjects=subjects)
    assert result.n_subjects == 5 and result.subject_differences == {
        "P0": 6,
        "P1": 0,
        "P2": 0,
        "P3": 0,
        "P4": 0,
    }
    # a resample draws P0 K ~ Binomial(5, 1/5) times: P(K = 0) = 0.33 > 2.5 %, P(K ≤ 2) = 0.94,
    # P(K ≤ 3) = 0.993, so the interval is [0, 3 × 6] levels, in whole subjects
    assert (result.ci_low, result.ci_high) == (0.0, 18.0)
    assert result.p_value == 1.0 and result.verdict == "no significant difference"
    # each session its own subject: units of 3 levels, 10 of them
    by_session = compare_methods(a, b)
    assert by_session.n_subjects == 10 and by_session.ci_high % 3 == 0 and by_session.ci_high < 18
    again = compare_methods(a, b, subjects=subjects)
    assert (again.ci_low, again.ci_high) == (result.ci_low, result.ci_high)  # fixed seed


def test_monte_carlo_beyond_the_exact_limit() -> None:
    a = _scores(_sessions(6, True))
    b = _scores({f"S{k}": MISS_ONE for k in range(6)})
    config = CompareConfig(max_exact_subjects=4, permutations=20_000, seed=3)
    result = compare_methods(a, b, config=config)
    assert result.p_method == "monte carlo" and result.p_value == pytest.approx(2 / 64, abs=0.006)
    assert compare_methods(a, b, config=config).p_value == result.p_value  # seeded
    assert "Monte Carlo" in result.sentence()
    p, method = sign_flip_p([1] * 30, permutations=5000)
    assert method == "monte carlo" and p == pytest.approx(1 / 5001, abs=2 / 5001)


def test_holm_on_a_known_vector() -> None:
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.6]) == [1.0, 1.0]  # capped at 1
    assert holm([0.04, 0.001, 0.02, 0.3]) == pytest.approx([0.08, 0.004, 0.06, 0.3])
    assert holm([]) == []
    assert holm([0.01], family_size=3) == pytest.approx([0.03])  # two comparisons still to come
    # a partial report's adjusted p only goes down as the planned comparisons come in
    assert holm([0.03], family_size=2) == pytest.approx([0.06])
    assert holm([0.03, 0.01]) == pytest.approx([0.03, 0.02])
    with pytest.raises(ValueError, match="smaller"):
        holm([0.1, 0.2], family_size=1)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        holm([math.nan])


def test_holm_can_turn_a_verdict_and_applies_study_wide() -> None:
    a = _scores(_sessions(6, True))
    b = _scores({f"S{k}": MISS_ONE for k in range(6)})
    alone = compare_methods(a, b, names=("Fusion", "Force"))
    assert alone.verdict == "better"
    # fusion_claim adjusts its own two comparisons: 0.03125 × 2 = 0.0625 ≥ 0.05
    pairs, conclusion = fusion_claim({"Fusion": a, "Force": b, "US": a})
    assert [p.p_adjusted for p in pairs] == pytest.approx([0.0625, 1.0])
    assert [p.adjusted_over for p in pairs] == [2, 2]
    assert [p.verdict for p in pairs] == ["no significant difference", "tie"]
    assert "Holm-adjusted over 2 comparisons p = 0.0625" in pairs[0].sentence()
    assert "No significant evidence that it is worse" in conclusion
    unadjusted, _ = fusion_claim({"Fusion": a, "Force": b, "US": a}, adjust=False)
    assert unadjusted[0].verdict == "better" and unadjusted[0].p_adjusted is None
    # adjusting again starts from the unadjusted p: a study-wide family of 4 replaces the claim's 2
    again = adjust_holm(pairs + pairs)
    assert [p.p_adjusted for p in again] == pytest.approx([0.125, 1.0, 0.125, 1.0])
    study = adjust_claims({"seed 0": unadjusted, "seed 1": unadjusted})
    assert set(study) == {"seed 0", "seed 1"}
    for found, text in study.values():
        assert [p.adjusted_over for p in found] == [4, 4]
        assert found[0].p_adjusted == pytest.approx(0.125) and found[0].verdict == "no significant difference"
        assert text.startswith("Fusion: no significant difference against Force; tie against US")
        assert "(p Holm-adjusted over 4 comparisons)" in text
    # twelve subjects all +1: p = 2/4096, significant after Holm over 4
    a12 = _scores(_sessions(12, True))
    b12 = _scores({f"S{k}": MISS_ONE for k in range(12)})
    strong = compare_methods(a12, b12, names=("Fusion", "Force"))
    (adjusted, *_rest), text = adjust_claims({"x": [strong, strong, strong, strong]})["x"]
    assert adjusted.p_adjusted == pytest.approx(4 * 2 / 4096) and adjusted.verdict == "better"
    assert "significantly better than every single modality" in text


def test_to_dict_is_json_ready() -> None:
    a = _scores(_sessions(6, True))
    b = _scores({f"S{k}": MISS_ONE for k in range(6)})
    (pair, _), _ = fusion_claim({"Fusion": a, "Force": b, "US": a})
    doc = json.loads(json.dumps(pair.to_dict(), allow_nan=False))
    assert doc["n_subjects"] == 6 and doc["p_adjusted"] == pytest.approx(0.0625)
    assert doc["verdict"] == "no significant difference" and doc["difference"] == 6
    assert doc["config"]["min_subjects"] == 5 and doc["sentence"] == pair.sentence()
    assert doc["subject_differences"]["S0"] == 1


def test_sign_test_matches_the_binomial_tail() -> None:
    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(5, 5) == 1.0
    assert sign_test_p(9, 1) == pytest.approx(2 * (1 + 10) / 2**10)
    assert sign_test_p(1, 9) == sign_test_p(9, 1)
    assert sign_test_p(12, 3) == pytest.approx(2 * sum(math.comb(15, i) for i in range(4)) / 2**15)


def test_methods_scored_on_different_levels_are_refused() -> None:
    with pytest.raises(ValueError, match="different levels"):
        compare_methods(_scores(_sessions(2, True)), _scores(_sessions(3, True)))
    with pytest.raises(ValueError, match="min_subjects"):
        compare_methods(
            _scores(_sessions(2, True)), _scores(_sessions(2, True)), config=CompareConfig(min_subjects=0)
        )

"""The study record: per-family Table IV and abstention counts on hand-made outcomes, fields the analysis
results do not carry counted as None (not zero), and findings that follow the numbers."""

from __future__ import annotations

import numpy as np
import pytest

from spinefuse.studies.unseen.outcomes import SessionOutcome
from spinefuse.studies.unseen.study import BundleInfo, UnseenStudy, abstention_counts, family_table, findings


def test_family_table_counts_and_distances(flagged: list[SessionOutcome]) -> None:
    table = family_table(flagged)
    rows = {r.method: r for r in table.rows}
    assert [r.method for r in table.rows] == ["Force", "US"]
    force, us = rows["Force"], rows["US"]
    assert (force.n_correct, force.n_levels, force.n_distances) == (3, 6, 5)  # L4 of s1 abstained
    assert (force.n_abstained, force.n_wrong, force.n_missed) == (1, 1, 1)
    d = [1.0, 1.0, 2.0, 0.0, 10.0]
    assert force.distance_mean_mm == pytest.approx(np.mean(d))
    assert force.distance_std_mm == pytest.approx(np.std(d))
    assert (us.n_correct, us.n_levels, us.n_distances) == (2, 6, 3)  # the session it did not run: 0/3


def test_abstention_counts_exact(flagged: list[SessionOutcome]) -> None:
    force = abstention_counts([s.methods["force"] for s in flagged], low_confidence=0.5)
    # L4 of s1 overlaps its label (IoU 0.8) but is abstained: not correct
    assert (force.levels, force.correct, force.abstained, force.wrong, force.missed) == (6, 3, 1, 1, 1)
    assert force.abstained_levels == 1 and force.correct_abstained == 1
    assert force.low_confidence == 1  # L4 of s1 at 0.4
    assert force.confident_wrong == 1  # L3 of s2: wrong at 0.9, not abstained
    assert force.method_abstained_sessions == 0 and force.not_run_sessions == 0
    us = abstention_counts([s.methods["us"] for s in flagged], low_confidence=0.5)
    assert (us.correct, us.abstained, us.wrong, us.missed, us.not_run_sessions) == (2, 1, 0, 3, 1)
    assert us.method_abstained_sessions == 1
    assert us.abstained_levels == 1 and us.correct_abstained == 0
    assert us.confident_wrong == 0  # its wrong level is at 0.3 and abstained


def test_fields_not_carried_are_none_not_zero(unflagged: list[SessionOutcome]) -> None:
    force = abstention_counts([s.methods["force"] for s in unflagged])
    assert force.abstained_levels is None and force.method_abstained_sessions is None
    assert force.raw_correct is None
    # without flags, the low-confidence correct level is not abstained, the wrong 0.9 one is still wrong
    assert force.confident_wrong == 1 and force.low_confidence == 1


def test_a_partial_study_names_the_families_pending(
    unflagged: list[SessionOutcome], info: BundleInfo
) -> None:
    partial = UnseenStudy({"invivo": unflagged}, info, {}, planned=("invivo", "phantom"))
    assert partial.pending() == ["phantom"]


def test_findings_follow_the_numbers(flagged: list[SessionOutcome], info: BundleInfo) -> None:
    text = findings(UnseenStudy({"invivo": flagged}, info, {}))
    assert "On the 1 family its training never used: Force 3/6 (50 %), US 2/6 (33 %)" in text[0]
    assert "invivo: most levels correct: Force (3/6); fewest: US (2/6)." in text

"""The claim check of the unseen-families study: fusion against each single modality over subjects,
Holm-adjusted over every comparison of the study."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from spinefuse.studies.unseen.claims import study_claims
from spinefuse.studies.unseen.report import study_markdown
from spinefuse.studies.unseen.study import UnseenStudy


def test_the_claim_check_is_over_subjects_and_holm_adjusted(
    claim_study: Callable[[int], UnseenStudy],
) -> None:
    # 6 subjects each +1 for fusion over force: exact p = 2/64; Holm over the study's 2 comparisons doubles it
    pairs, _ = study_claims(claim_study(6))["invivo"]
    vs_force, vs_us = pairs
    assert vs_force.p_value == pytest.approx(2 / 64) and vs_force.p_adjusted == pytest.approx(4 / 64)
    assert vs_force.verdict == "no significant difference" and vs_us.verdict == "tie"
    pairs, conclusion = study_claims(claim_study(7))["invivo"]
    assert pairs[0].p_adjusted == pytest.approx(4 / 128) and pairs[0].verdict == "better"
    assert pairs[0].n_subjects == 7 and pairs[0].difference == 7
    assert "better against Force" in conclusion and "tie against US" in conclusion
    assert study_claims(claim_study(4))["invivo"][0][0].verdict == "insufficient data"
    md = study_markdown(claim_study(7))
    assert "| invivo | better (+7 levels, 7 subjects, Holm p = 0.031) | tie" in md

"""The unseen-families study: per-family Table IV and abstention counts on hand-made outcomes, reading the
analysis result's optional fields, the held-out cohort's plan, and one small run end to end."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from spinefuse.evaluate.levels import LevelScore, SessionScores
from spinefuse.io.session import Labels, LevelSegment
from spinefuse.protocol import is_optimal
from spinefuse.studies.unseen import (
    NA,
    BundleInfo,
    ConventionOutcome,
    LevelOutcome,
    MethodOutcome,
    SessionOutcome,
    UnseenConfig,
    UnseenStudy,
    abstention_counts,
    family_table,
    findings,
    method_outcome,
    missed_scores,
    optimal_plans,
    run_unseen_study,
    study_claims,
    study_markdown,
    true_convention,
)

LABELS = Labels(
    levels=(
        LevelSegment("L5", start_mm=10.0, end_mm=20.0),
        LevelSegment("L4", start_mm=40.0, end_mm=50.0),
        LevelSegment("L3", start_mm=70.0, end_mm=80.0),
    )
)


def _score(level: str, lab: tuple[float, float], pred: tuple[float, float] | None, iou: float) -> LevelScore:
    if pred is None:
        return LevelScore(level, lab, None, 0.0, False, None, 0)
    d = abs((pred[0] + pred[1]) / 2 - (lab[0] + lab[1]) / 2)
    return LevelScore(level, lab, pred, iou, iou > 0.5, d, 1)


def _outcome(
    method: str,
    scores: list[LevelScore],
    confidences: list[float | None],
    abstained: list[bool | None] | None,
    method_abstained: bool | None = None,
) -> MethodOutcome:
    flags = abstained if abstained is not None else [None] * len(scores)
    # as `evaluate.levels.score_session` scores them: an abstained level is never correct
    scores = [
        s._replace(abstained=True, correct=False) if a else s for s, a in zip(scores, flags, strict=True)
    ]
    return MethodOutcome(
        method=method,
        scores=SessionScores(levels=tuple(scores)),
        levels=tuple(LevelOutcome(s, c, a) for s, c, a in zip(scores, confidences, flags, strict=True)),
        ran=True,
        method_abstained=method_abstained,
        level_flags=abstained is not None,
    )


def _sessions(with_flags: bool) -> list[SessionOutcome]:
    """Two sessions of three labelled levels each. Force: 4 correct (distances 1, 1, 2, 0), one wrong at
    confidence 0.9 (distance 10), one not predicted. US: correct 2, one wrong at confidence 0.3, and in
    session 2 the method did not run (missed: 3)."""
    lab = [(10.0, 20.0), (40.0, 50.0), (70.0, 80.0)]
    f1 = [
        _score("L5", lab[0], (11, 21), 0.8),
        _score("L4", lab[1], (41, 51), 0.8),
        _score("L3", lab[2], None, 0),
    ]
    f2 = [
        _score("L5", lab[0], (12, 22), 0.7),
        _score("L4", lab[1], (40, 50), 1.0),
        _score("L3", lab[2], (80, 90), 0),
    ]
    u1 = [
        _score("L5", lab[0], (10, 20), 1.0),
        _score("L4", lab[1], (42, 52), 0.7),
        _score("L3", lab[2], (60, 62), 0),
    ]
    flags = (lambda v: v) if with_flags else (lambda v: None)
    force1 = _outcome("force", f1, [0.9, 0.4, None], flags([False, True, None]), flags(False))
    force2 = _outcome("force", f2, [0.8, 0.7, 0.9], flags([False, False, False]), flags(False))
    us1 = _outcome("us", u1, [0.95, 0.6, 0.3], flags([False, False, True]), flags(False))
    us2 = MethodOutcome(
        "us",
        missed_scores(LABELS),
        tuple(LevelOutcome(s, None, None) for s in missed_scores(LABELS).levels),
        ran=False,
        reason="no vertebral pattern",
        method_abstained=flags(True),
        level_flags=with_flags,
    )
    return [
        SessionOutcome(
            "invivo", "s1", "", {"force": force1, "us": us1}, ConventionOutcome("applied", "applied")
        ),
        SessionOutcome(
            "invivo", "s2", "", {"force": force2, "us": us2}, ConventionOutcome("applied", "reaction")
        ),
    ]


def test_family_table_counts_and_distances() -> None:
    table = family_table(_sessions(with_flags=True))
    rows = {r.method: r for r in table.rows}
    assert [r.method for r in table.rows] == ["Force", "US"]
    force, us = rows["Force"], rows["US"]
    assert (force.n_correct, force.n_levels, force.n_distances) == (3, 6, 5)  # L4 of s1 abstained
    assert (force.n_abstained, force.n_wrong, force.n_missed) == (1, 1, 1)
    d = [1.0, 1.0, 2.0, 0.0, 10.0]
    assert force.distance_mean_mm == pytest.approx(np.mean(d))
    assert force.distance_std_mm == pytest.approx(np.std(d))
    assert (us.n_correct, us.n_levels, us.n_distances) == (2, 6, 3)  # the session it did not run: 0/3


def test_abstention_counts_exact() -> None:
    sessions = _sessions(with_flags=True)
    force = abstention_counts([s.methods["force"] for s in sessions], low_confidence=0.5)
    # L4 of s1 overlaps its label (IoU 0.8) but is abstained: not correct
    assert (force.levels, force.correct, force.abstained, force.wrong, force.missed) == (6, 3, 1, 1, 1)
    assert force.abstained_levels == 1 and force.correct_abstained == 1
    assert force.low_confidence == 1  # L4 of s1 at 0.4
    assert force.confident_wrong == 1  # L3 of s2: wrong at 0.9, not abstained
    assert force.method_abstained_sessions == 0 and force.not_run_sessions == 0
    us = abstention_counts([s.methods["us"] for s in sessions], low_confidence=0.5)
    assert (us.correct, us.abstained, us.wrong, us.missed, us.not_run_sessions) == (2, 1, 0, 3, 1)
    assert us.method_abstained_sessions == 1
    assert us.abstained_levels == 1 and us.correct_abstained == 0
    assert us.confident_wrong == 0  # its wrong level is at 0.3 and abstained


def test_fields_not_carried_are_na_not_zero() -> None:
    sessions = _sessions(with_flags=False)
    force = abstention_counts([s.methods["force"] for s in sessions])
    assert force.abstained_levels is None and force.method_abstained_sessions is None
    assert force.raw_correct is None
    # without flags, the low-confidence correct level is not abstained, the wrong 0.9 one is still wrong
    assert force.confident_wrong == 1 and force.low_confidence == 1
    info = BundleInfo("b", "0" * 64, "SIMULATED", ("paper",), "test")
    md = study_markdown(UnseenStudy({"invivo": sessions}, info, {"subjects": 2}))
    row = next(line for line in md.splitlines() if line.startswith("| invivo | Force | 6 |"))
    assert row.split(" | ")[8:10] == [NA, NA]
    assert "SIMULATED" in md
    flagged = study_markdown(UnseenStudy({"invivo": _sessions(True)}, info, {"subjects": 2}))
    row = next(line for line in flagged.splitlines() if line.startswith("| invivo | Force | 6 |"))
    assert row.split(" | ")[3:10] == ["3", "1", "1", "1", "0", "0/2", "1"]
    partial = UnseenStudy({"invivo": sessions}, info, {}, planned=("invivo", "phantom"))
    assert partial.pending() == ["phantom"]
    assert "PARTIAL: not evaluated (yet): phantom." in study_markdown(partial)
    assert "PARTIAL" not in md


def test_findings_follow_the_numbers() -> None:
    info = BundleInfo("b", "0" * 64, "SIMULATED", ("paper",), "test")
    text = findings(UnseenStudy({"invivo": _sessions(True)}, info, {}))
    assert "On the 1 family its training never used: Force 3/6 (50 %), US 2/6 (33 %)" in text[0]
    assert "invivo: most levels correct: Force (3/6); fewest: US (2/6)." in text


def test_method_outcome_reads_optional_fields() -> None:
    scores = SessionScores(
        levels=(
            _score("L5", (10, 20), (10, 20), 1.0),
            _score("L4", (40, 50), (41, 51), 0.8),
            _score("L3", (70, 80), None, 0),
        )
    )
    lv = [SimpleNamespace(level="L5", confidence=0.9, abstained=False)]
    lv.append(SimpleNamespace(level="L4", confidence=0.3, abstained=True))
    new = SimpleNamespace(
        variant="fusion", ran=True, scores=scores, levels=lv, reason=None, abstained=False, raw_scores=scores
    )
    out = method_outcome(new, LABELS)
    assert out.method_abstained is False and out.level_flags and out.raw_scores is scores
    assert [x.abstained for x in out.levels] == [False, True, None]
    assert [x.confidence for x in out.levels] == [0.9, 0.3, None]
    old = SimpleNamespace(
        variant="fusion",
        ran=True,
        scores=scores,
        levels=[SimpleNamespace(level="L5", confidence=0.9)],
        reason=None,
    )
    out = method_outcome(old, LABELS)
    assert out.method_abstained is None and not out.level_flags and out.raw_scores is None
    assert [x.abstained for x in out.levels] == [None, None, None]
    not_run = SimpleNamespace(
        variant="us", ran=False, scores=None, levels=(), reason="no frames", abstained=True
    )
    out = method_outcome(not_run, LABELS)
    assert out.scores.n_levels == 3 and out.scores.n_correct == 0 and out.method_abstained is True


def test_true_convention() -> None:
    assert true_convention({"simulated": True}) == "reaction"
    on_tissue = {"simulated": True, "extra": {"randomisation": {"contact": {"reports": "on_tissue"}}}}
    assert true_convention(on_tissue) == "applied"
    assert true_convention({"simulated": False}) is None


def test_optimal_plans_one_per_subject_from_the_full_cohort() -> None:
    from spinefuse.sim import get_family
    from spinefuse.sim.cohort import CohortSpec, plan_cohort

    plans = optimal_plans("foreign-sensor", seed=7, subjects=4)
    assert len(plans) == 4 and len({p.subject.subject_id for p in plans}) == 4
    assert all(is_optimal(p.subject.bmi, p.protocol.force_setpoint_n, p.protocol.speed_mm_s) for p in plans)
    fam = get_family("foreign-sensor")
    spec = CohortSpec(datasets=(2,), subjects={2: 4}, setpoints_n=(10.0, 15.0), speeds_mm_s=(20.0,))
    full = {p.session_id: p.seed for p in plan_cohort(spec, 7, fam.anatomy, fam.seed_salt)}
    assert all(full[p.session_id] == p.seed for p in plans)
    assert {p.seed for p in plans} != {p.seed for p in optimal_plans("paper", seed=7, subjects=4)}


def test_run_end_to_end(tiny_bundle: Path, tmp_path: Path) -> None:
    config = UnseenConfig(families=("foreign-sensor",), subjects=1, seed=11, frame_size=(48, 36))
    study = run_unseen_study(tiny_bundle, config, work_dir=tmp_path)
    (session,) = study.families["foreign-sensor"]
    assert session.convention is not None and session.convention.truth == "applied"
    n = len(next(iter(session.methods.values())).scores.levels)
    assert n >= 3 and all(o.scores.n_levels == n for o in session.methods.values())
    assert study.unseen() == ["foreign-sensor"] and study.bundle.families == ("paper",)
    with pytest.raises(Exception, match="training seed"):
        run_unseen_study(
            tiny_bundle, UnseenConfig(families=("paper",), subjects=1, seed=4), work_dir=tmp_path
        )


def test_session_outcome_leaves_out_methods_the_bundle_lacks() -> None:
    from spinefuse.studies.unseen import session_outcome

    scores = SessionScores(levels=(_score("L5", (10, 20), (10, 20), 1.0),))
    ran = SimpleNamespace(
        variant="fusion",
        ran=True,
        scores=scores,
        levels=[SimpleNamespace(level="L5", confidence=0.8)],
        reason=None,
    )
    absent = SimpleNamespace(variant="force", ran=False, scores=None, levels=(), reason="no force localiser")
    analysis = SimpleNamespace(
        source="x.mcap",
        labels=Labels(levels=(LevelSegment("L5", start_mm=10.0, end_mm=20.0),)),
        session={"metadata": {"session_id": "x", "simulated": True}},
        methods={"fusion": ran, "force": absent},
        models={"localisers": {"fusion": {}}},
        signals=SimpleNamespace(force=None),
        warnings=("w",),
    )
    out = session_outcome(analysis, "paper")
    assert list(out.methods) == ["fusion"] and out.methods["fusion"].scores.n_correct == 1
    assert out.convention == ConventionOutcome("reaction", None, None, None)
    assert out.informative is None and out.warnings == ("w",)


def _claim_study(n_subjects: int) -> UnseenStudy:
    """`n_subjects` sessions (one per subject): fusion and US get all three levels, force misses L3."""
    lab = [(10.0, 20.0), (40.0, 50.0), (70.0, 80.0)]
    right = [_score(lv, lab[i], lab[i], 1.0) for i, lv in enumerate(("L5", "L4", "L3"))]
    force = [*right[:2], _score("L3", lab[2], None, 0)]
    sessions = [
        SessionOutcome(
            "invivo",
            f"S{k}",
            "",
            {
                "force": _outcome("force", force, [0.9, 0.9, None], None),
                "us": _outcome("us", right, [0.9] * 3, None),
                "fusion": _outcome("fusion", right, [0.9] * 3, None),
            },
        )
        for k in range(n_subjects)
    ]
    info = BundleInfo("b", "0" * 64, "SIMULATED", ("paper",), "test")
    return UnseenStudy({"invivo": sessions}, info, {"subjects": n_subjects})


def test_the_claim_check_is_over_subjects_and_holm_adjusted() -> None:
    # 6 subjects each +1 for fusion over force: exact p = 2/64; Holm over the study's 2 comparisons doubles it
    pairs, _ = study_claims(_claim_study(6))["invivo"]
    vs_force, vs_us = pairs
    assert vs_force.p_value == pytest.approx(2 / 64) and vs_force.p_adjusted == pytest.approx(4 / 64)
    assert vs_force.verdict == "no significant difference" and vs_us.verdict == "tie"
    pairs, conclusion = study_claims(_claim_study(7))["invivo"]
    assert pairs[0].p_adjusted == pytest.approx(4 / 128) and pairs[0].verdict == "better"
    assert pairs[0].n_subjects == 7 and pairs[0].difference == 7
    assert "better against Force" in conclusion and "tie against US" in conclusion
    assert study_claims(_claim_study(4))["invivo"][0][0].verdict == "insufficient data"
    md = study_markdown(_claim_study(7))
    assert "| invivo | better (+7 levels, 7 subjects, Holm p = 0.031) | tie" in md

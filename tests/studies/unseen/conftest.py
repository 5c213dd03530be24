"""Hand-made outcomes of the unseen-families study: two sessions with and without the optional fields of
the analysis result, and studies of n subjects for the claim check."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from spinefuse.evaluate.levels import LevelScore, SessionScores, missed_scores
from spinefuse.io.session import Labels, LevelSegment
from spinefuse.studies.unseen.outcomes import ConventionOutcome, LevelOutcome, MethodOutcome, SessionOutcome
from spinefuse.studies.unseen.study import BundleInfo, UnseenStudy

LABELS = Labels(
    levels=(
        LevelSegment("L5", start_mm=10.0, end_mm=20.0),
        LevelSegment("L4", start_mm=40.0, end_mm=50.0),
        LevelSegment("L3", start_mm=70.0, end_mm=80.0),
    )
)
"""Three labelled levels [mm along the scan]."""
ScoreOf = Callable[[str, tuple[float, float], tuple[float, float] | None, float], LevelScore]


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


INFO = BundleInfo("b", "0" * 64, "SIMULATED", ("paper",), "test")
"""A bundle trained on the 'paper' family."""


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
    return UnseenStudy({"invivo": sessions}, INFO, {"subjects": n_subjects})


@pytest.fixture
def labels() -> Labels:
    return LABELS


@pytest.fixture
def level_score() -> ScoreOf:
    """``level_score(level, labelled, predicted, iou)``: the `LevelScore` of one labelled level (extents [mm];
    predicted None: not found; correct above IoU 0.5; distance between the centres [mm])."""
    return _score


@pytest.fixture
def flagged() -> list[SessionOutcome]:
    """`_sessions` with every optional field of the analysis result."""
    return _sessions(with_flags=True)


@pytest.fixture
def unflagged() -> list[SessionOutcome]:
    """`_sessions` of results that carry no abstention flags."""
    return _sessions(with_flags=False)


@pytest.fixture
def info() -> BundleInfo:
    return INFO


@pytest.fixture
def claim_study() -> Callable[[int], UnseenStudy]:
    """``claim_study(n)``: a study of `n` subjects where fusion gains one level over force on each."""
    return _claim_study

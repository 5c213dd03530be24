"""Reading an analysis result into the study's outcomes: optional fields it lacks are None ('n/a'), the
simulated sensor's force convention, and methods the bundle has no localiser for left out."""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace

from spinefuse.evaluate.levels import LevelScore, SessionScores
from spinefuse.io.session import Labels, LevelSegment
from spinefuse.studies.unseen.outcomes import (
    ConventionOutcome,
    method_outcome,
    session_outcome,
    true_convention,
)

ScoreOf = Callable[..., LevelScore]
"""The `level_score` fixture."""


def _result_without_flags(scores: SessionScores, confidence: float) -> SimpleNamespace:
    """A fusion result of an analysis that carries no abstention flags and no raw scores, its first level
    reported at `confidence`."""
    return SimpleNamespace(
        variant="fusion",
        ran=True,
        scores=scores,
        levels=[SimpleNamespace(level="L5", confidence=confidence)],
        reason=None,
    )


def test_method_outcome_reads_optional_fields(labels: Labels, level_score: ScoreOf) -> None:
    scores = SessionScores(
        levels=(
            level_score("L5", (10, 20), (10, 20), 1.0),
            level_score("L4", (40, 50), (41, 51), 0.8),
            level_score("L3", (70, 80), None, 0),
        )
    )
    lv = [SimpleNamespace(level="L5", confidence=0.9, abstained=False)]
    lv.append(SimpleNamespace(level="L4", confidence=0.3, abstained=True))
    new = SimpleNamespace(
        variant="fusion", ran=True, scores=scores, levels=lv, reason=None, abstained=False, raw_scores=scores
    )
    out = method_outcome(new, labels)
    assert out.method_abstained is False and out.level_flags and out.raw_scores is scores
    assert [x.abstained for x in out.levels] == [False, True, None]
    assert [x.confidence for x in out.levels] == [0.9, 0.3, None]
    out = method_outcome(_result_without_flags(scores, 0.9), labels)
    assert out.method_abstained is None and not out.level_flags and out.raw_scores is None
    assert [x.abstained for x in out.levels] == [None, None, None]
    not_run = SimpleNamespace(
        variant="us", ran=False, scores=None, levels=(), reason="no frames", abstained=True
    )
    out = method_outcome(not_run, labels)
    assert out.scores.n_levels == 3 and out.scores.n_correct == 0 and out.method_abstained is True


def test_true_convention() -> None:
    assert true_convention({"simulated": True}) == "reaction"
    on_tissue = {"simulated": True, "extra": {"randomisation": {"contact": {"reports": "on_tissue"}}}}
    assert true_convention(on_tissue) == "applied"
    assert true_convention({"simulated": False}) is None


def test_session_outcome_leaves_out_methods_the_bundle_lacks(level_score: ScoreOf) -> None:
    scores = SessionScores(levels=(level_score("L5", (10, 20), (10, 20), 1.0),))
    absent = SimpleNamespace(variant="force", ran=False, scores=None, levels=(), reason="no force localiser")
    analysis = SimpleNamespace(
        source="x.mcap",
        labels=Labels(levels=(LevelSegment("L5", start_mm=10.0, end_mm=20.0),)),
        session={"metadata": {"session_id": "x", "simulated": True}},
        methods={"fusion": _result_without_flags(scores, 0.8), "force": absent},
        models={"localisers": {"fusion": {}}},
        signals=SimpleNamespace(force=None),
        warnings=("w",),
    )
    out = session_outcome(analysis, "paper")
    assert list(out.methods) == ["fusion"] and out.methods["fusion"].scores.n_correct == 1
    assert out.convention == ConventionOutcome("reaction", None, None, None)
    assert out.informative is None and out.warnings == ("w",)

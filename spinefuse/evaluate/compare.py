"""Paired comparison of two level localisers on the same labelled levels.

Every labelled level of every test session is one pair: (method A correct?, method B correct?). The
comparison counts the discordant pairs, tests them with the exact two-sided sign test (McNemar's exact
test: under "no difference" each discordant pair favours A with probability 1/2), and gives a bootstrap
percentile interval of the difference in levels correct (A − B), resampling whole clusters — subjects,
sessions or single levels — with replacement under a fixed seed.

The verdict is computed from the data, never assumed:

- ``tie``: both methods classify the same number of levels correctly (identical per-level results are the
  strongest tie); nothing tells them apart.
- ``better`` / ``worse``: the sign test is significant at `alpha` *and* the bootstrap interval excludes 0.
- ``no significant difference``: the counts differ, but not enough for both criteria.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from ..config import Config
from ..errors import InputError
from .levels import SessionScores

Unit = Literal["subject", "session", "level"]
Verdict = Literal["tie", "better", "worse", "no significant difference"]


@dataclass(frozen=True)
class CompareConfig(Config):
    """Settings of a paired comparison (recorded beside every result)."""

    unit: Unit = "subject"
    """What the bootstrap resamples: whole subjects (default), sessions, or single levels."""
    resamples: int = 10_000
    confidence: float = 0.95
    alpha: float = 0.05
    """Significance level of the exact sign test."""
    seed: int = 0


@dataclass(frozen=True)
class PairedComparison:
    """A against B on `n_pairs` labelled levels."""

    a: str
    b: str
    n_pairs: int
    a_correct: int
    b_correct: int
    a_only: int
    """Levels A classified correctly and B did not."""
    b_only: int
    p_value: float
    """Exact two-sided sign test on the discordant pairs (1.0 when there are none)."""
    ci_low: float
    ci_high: float
    """Bootstrap percentile interval of `difference` [levels] at `config.confidence`."""
    n_clusters: int
    config: CompareConfig
    verdict: Verdict

    @property
    def difference(self) -> int:
        """Levels correct by A minus levels correct by B."""
        return self.a_correct - self.b_correct

    def sentence(self) -> str:
        """One line stating the result, written from the numbers."""
        interval = (
            f"{self.config.confidence:.0%} bootstrap interval of the difference "
            f"[{self.ci_low:+.1f}, {self.ci_high:+.1f}] levels over {self.n_clusters} {self.config.unit}s"
        )
        counts = f"{self.a} {self.a_correct}/{self.n_pairs}, {self.b} {self.b_correct}/{self.n_pairs}"
        if self.verdict == "tie":
            how = (
                "identical per-level results"
                if self.a_only == self.b_only == 0
                else (f"{self.a_only} level(s) only {self.a} got, {self.b_only} only {self.b} got")
            )
            return f"{self.a} and {self.b} tie ({counts}; {how})."
        detail = (
            f"{counts}; {self.a_only} level(s) only {self.a} got, {self.b_only} only {self.b} got; "
            f"exact sign test p = {self.p_value:.3g}; {interval}"
        )
        if self.verdict == "no significant difference":
            return f"No significant difference between {self.a} and {self.b} ({detail})."
        return f"{self.a} is significantly {self.verdict} than {self.b} ({detail})."

    def to_dict(self) -> dict[str, Any]:
        return asdict(self) | {"difference": self.difference, "sentence": self.sentence()}


def sign_test_p(a_only: int, b_only: int) -> float:
    """Exact two-sided sign test: P(a split at least as uneven as `a_only` : `b_only` | p = 1/2)."""
    n = a_only + b_only
    if n == 0:
        return 1.0
    k = min(a_only, b_only)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def level_outcomes(scores: Sequence[SessionScores]) -> dict[tuple[str, str], bool]:
    """(session, level) → correctly classified, for every labelled level of `scores`."""
    out: dict[tuple[str, str], bool] = {}
    for per in scores:
        for level in per.levels:
            key = (per.session, level.level)
            if key in out:
                raise InputError(f"session {per.session!r} has level {level.level} twice")
            out[key] = bool(level.correct)
    return out


def compare_methods(
    a: Sequence[SessionScores],
    b: Sequence[SessionScores],
    *,
    names: tuple[str, str] = ("A", "B"),
    subjects: Mapping[str, str] | None = None,
    config: CompareConfig | None = None,
) -> PairedComparison:
    """Compare two methods' scores of the same sessions level by level.

    `subjects` maps session → subject (for `unit='subject'`; a session missing from it is its own
    subject). Both methods must score exactly the same (session, level) pairs."""
    config = config or CompareConfig()
    if not 0.0 < config.confidence < 1.0 or config.resamples < 1:
        raise InputError(f"confidence must lie in (0, 1) and resamples be ≥ 1: {config}")
    out_a, out_b = level_outcomes(a), level_outcomes(b)
    if set(out_a) != set(out_b):
        only = sorted(set(out_a) ^ set(out_b))[:3]
        raise InputError(f"{names[0]} and {names[1]} were scored on different levels, e.g. {only}")
    keys = sorted(out_a)
    wins_a = np.array([out_a[k] for k in keys], dtype=bool)
    wins_b = np.array([out_b[k] for k in keys], dtype=bool)
    a_only = int(np.sum(wins_a & ~wins_b))
    b_only = int(np.sum(wins_b & ~wins_a))
    diff = wins_a.astype(np.int64) - wins_b.astype(np.int64)
    cluster_of = [_cluster(k, config.unit, subjects) for k in keys]
    names_c = sorted(set(cluster_of))
    index = {c: i for i, c in enumerate(names_c)}
    per_cluster = np.zeros(len(names_c), dtype=np.int64)
    np.add.at(per_cluster, [index[c] for c in cluster_of], diff)
    low, high = _bootstrap_interval(per_cluster, config)
    p = sign_test_p(a_only, b_only)
    a_correct, b_correct = int(wins_a.sum()), int(wins_b.sum())
    verdict: Verdict
    if a_correct == b_correct:
        verdict = "tie"
    elif p < config.alpha and (low > 0 or high < 0):
        verdict = "better" if a_correct > b_correct else "worse"
    else:
        verdict = "no significant difference"
    return PairedComparison(
        names[0],
        names[1],
        len(keys),
        a_correct,
        b_correct,
        a_only,
        b_only,
        p,
        low,
        high,
        len(names_c),
        config,
        verdict,
    )


def _cluster(key: tuple[str, str], unit: Unit, subjects: Mapping[str, str] | None) -> str:
    session, level = key
    if unit == "level":
        return f"{session}/{level}"
    if unit == "session":
        return session
    return (subjects or {}).get(session, session)


def _bootstrap_interval(
    per_cluster: np.ndarray[Any, np.dtype[np.int64]], config: CompareConfig
) -> tuple[float, float]:
    """Percentile interval of the summed difference over clusters resampled with replacement."""
    n = len(per_cluster)
    if n == 0:
        return 0.0, 0.0
    rng = np.random.default_rng(config.seed)
    totals = np.empty(config.resamples, dtype=np.int64)
    for start in range(0, config.resamples, 1000):
        stop = min(config.resamples, start + 1000)
        picks = rng.integers(0, n, size=(stop - start, n))
        totals[start:stop] = per_cluster[picks].sum(axis=1)
    tail = (1.0 - config.confidence) / 2.0
    low, high = np.quantile(totals, [tail, 1.0 - tail])
    return float(low), float(high)


def fusion_claim(
    by_method: Mapping[str, Sequence[SessionScores]],
    *,
    subjects: Mapping[str, str] | None = None,
    config: CompareConfig | None = None,
    fusion: str = "Fusion",
    singles: tuple[str, ...] = ("Force", "US"),
) -> tuple[list[PairedComparison], str]:
    """Fusion against each single modality, and the conclusion those comparisons support.

    The paper's claim is that fusion is at least as good as the better single modality. The conclusion
    says which of: fusion significantly better than both; significantly worse than one (the claim fails
    here); tied with both (the data cannot tell the methods apart, so it neither supports nor refutes the
    claim); or no significant difference from at least one."""
    comparisons = [
        compare_methods(by_method[fusion], by_method[s], names=(fusion, s), subjects=subjects, config=config)
        for s in singles
    ]
    verdicts = {c.b: c.verdict for c in comparisons}
    worse = [s for s, v in verdicts.items() if v == "worse"]
    if worse:
        conclusion = (
            f"{fusion} is significantly worse than {' and '.join(worse)}: the claim fails on these data."
        )
    elif all(v == "better" for v in verdicts.values()):
        conclusion = f"{fusion} is significantly better than every single modality."
    elif all(v == "tie" for v in verdicts.values()):
        conclusion = (
            f"{fusion} ties with {' and '.join(verdicts)}: the data cannot tell the methods apart, so they "
            "neither support nor refute the claim."
        )
    else:
        parts = [f"{v} against {s}" for s, v in verdicts.items()]
        conclusion = f"{fusion}: {'; '.join(parts)}. No significant evidence that it is worse than either."
    return comparisons, conclusion

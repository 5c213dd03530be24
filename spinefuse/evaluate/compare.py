"""Paired comparison of two level localisers on the same labelled levels, with the subject as the unit.

Both methods score the same labelled levels (session, level). The levels of one subject are not independent
(one anatomy, one image quality, one set of scans), so every inference is over **subjects**: per subject s,

    d_s = (levels of s that A classified correctly) − (levels of s that B classified correctly)

summed over the subject's sessions (session → subject by the `subjects` mapping; a session missing from it
is its own subject). The difference in levels correct, A − B, is Σ d_s.

- **Verdict test: exact two-sided sign-flip permutation test of the d_s.** Under "no difference" the
  labels A and B are exchangeable within a subject, so each d_s is as likely to be −d_s. The statistic is
  |Σ d_s|; p is the share of the 2^n sign flips of the n subjects with d_s ≠ 0 (subjects with d_s = 0
  flip to themselves) whose |Σ| is at least the observed one. All 2^n flips are enumerated for
  n ≤ `max_exact_subjects` (20); beyond, `permutations` random flips under the seed give the Monte Carlo
  p = (1 + hits) / (1 + permutations). It was chosen over the sign test because it weighs a subject by how
  many levels it separates the methods by, which is the quantity reported (the difference in levels), and
  it is exact with no distributional assumption. Its smallest p is 2 / 2^n: with n ≤ 5 subjects that differ,
  p ≥ 0.0625, so a difference can only be significant at α = 0.05 from 6 subjects that differ.
- Recorded beside it: the **exact two-sided sign test over subjects** (`p_sign`): how many subjects favour
  A against how many favour B, those with d_s = 0 left out.
- **Bootstrap**: a percentile interval of Σ d_s, resampling subjects with replacement under a fixed seed.
- **Multiple comparisons**: `holm` gives Holm–Bonferroni adjusted p-values; `adjust_holm` applies them to
  the comparisons of one study (all of them together: every seed, test set or family the study reports),
  `adjust_claims` to several fusion claims at once. `fusion_claim` adjusts its own comparisons unless told
  not to (the study then adjusts every claim together). The family is every comparison the study makes,
  ties and "insufficient data" included (fixed by the design, not chosen from the outcomes; conservative).
  The bootstrap interval is not adjusted.

The verdict is computed from the data, never assumed:

- ``tie``: identical per-level results (every level both right or both wrong). That is a description of the
  data, not an inference, so it stands whatever the number of subjects. Equal counts from different levels
  are *not* a tie: they are tested like any other difference (p = 1, since Σ d_s = 0).
- ``insufficient data``: fewer than `min_subjects` (5) subjects, or no labelled level; no verdict is drawn
  however large the difference in counts (one subject is one draw of anatomy, whatever its level count).
- ``better`` / ``worse``: the verdict test is significant at `alpha` (on the Holm-adjusted p when there is
  one) *and* the bootstrap interval over subjects excludes 0.
- ``no significant difference``: otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar, Literal, TypeVar

import numpy as np

from ..arrays import Int64Array
from ..config import Config
from ..errors import InputError
from .levels import SessionScores

Verdict = Literal["tie", "better", "worse", "no significant difference", "insufficient data"]
PermutationMethod = Literal["exact", "monte carlo"]
K = TypeVar("K", bound=Hashable)

MAX_EXACT_LIMIT = 24
"""Above this many subjects, enumerating every sign flip (2^n sums) is refused as a setting."""


@dataclass(frozen=True)
class CompareConfig(Config):
    """Settings of a paired comparison (recorded beside every result)."""

    resamples: int = 10_000
    """Bootstrap resamples of the subjects."""
    confidence: float = 0.95
    alpha: float = 0.05
    """Significance level of the verdict test (compared with the Holm-adjusted p where there is one)."""
    seed: int = 0
    min_subjects: int = 5
    """Fewer subjects than this: 'insufficient data' instead of a verdict."""
    max_exact_subjects: int = 20
    """Subjects with d_s ≠ 0 up to which the permutation test enumerates every sign flip."""
    permutations: int = 100_000
    """Random sign flips of the Monte Carlo permutation test beyond `max_exact_subjects`."""

    def check(self) -> None:
        if not 0.0 < self.confidence < 1.0 or self.resamples < 1:
            raise InputError(f"confidence must lie in (0, 1) and resamples be ≥ 1: {self}")
        if not 0.0 < self.alpha < 1.0:
            raise InputError(f"alpha must lie in (0, 1), not {self.alpha}")
        if self.min_subjects < 1 or self.permutations < 1:
            raise InputError(f"min_subjects and permutations must be ≥ 1: {self}")
        if not 0 <= self.max_exact_subjects <= MAX_EXACT_LIMIT:
            raise InputError(f"max_exact_subjects must lie in 0…{MAX_EXACT_LIMIT}: {self}")


@dataclass(frozen=True)
class PairedComparison(Config):
    """A against B on `n_pairs` labelled levels of `n_subjects` subjects (its record: every field, the
    difference and the sentence)."""

    DICT_EXTRA: ClassVar[tuple[str, ...]] = ("difference", "sentence")

    a: str
    b: str
    n_pairs: int
    a_correct: int
    b_correct: int
    a_only: int
    """Levels A classified correctly and B did not."""
    b_only: int
    n_subjects: int
    subjects_a_better: int
    """Subjects with d_s > 0 (A got more of their levels right)."""
    subjects_b_better: int
    p_value: float
    """Two-sided sign-flip permutation test of the per-subject differences (1.0 when none differs)."""
    p_method: PermutationMethod
    p_sign: float
    """Exact two-sided sign test over the subjects with d_s ≠ 0 (recorded; not the verdict test)."""
    ci_low: float
    ci_high: float
    """Bootstrap percentile interval of `difference` [levels] at `config.confidence`, over subjects."""
    config: CompareConfig
    verdict: Verdict
    subject_differences: dict[str, int] = field(default_factory=dict)
    """d_s per subject."""
    p_adjusted: float | None = None
    """Holm-adjusted `p_value` (`adjust_holm`); None when not adjusted."""
    adjusted_over: int | None = None
    """How many comparisons the Holm adjustment was over."""

    @property
    def difference(self) -> int:
        """Levels correct by A minus levels correct by B (Σ d_s)."""
        return self.a_correct - self.b_correct

    @property
    def p_verdict(self) -> float:
        """The p the verdict was drawn on: the Holm-adjusted one where there is one."""
        return self.p_value if self.p_adjusted is None else self.p_adjusted

    def sentence(self) -> str:
        """One line stating the result, written from the numbers."""
        counts = f"{self.a} {self.a_correct}/{self.n_pairs}, {self.b} {self.b_correct}/{self.n_pairs}"
        subjects = f"{self.n_subjects} subject{'s' if self.n_subjects != 1 else ''}"
        if self.verdict == "tie":
            return f"{self.a} and {self.b} tie ({counts}; identical per-level results over {subjects})."
        discordant = f"{self.a_only} level(s) only {self.a} got, {self.b_only} only {self.b} got"
        if self.verdict == "insufficient data":
            if self.n_pairs == 0:
                return f"Insufficient data to compare {self.a} and {self.b}: no labelled levels."
            return (
                f"Insufficient data for a verdict between {self.a} and {self.b} ({counts}; {discordant}; "
                f"only {subjects}; at least {self.config.min_subjects} are needed for a verdict)."
            )
        neither = self.n_subjects - self.subjects_a_better - self.subjects_b_better
        test = (
            "exact sign-flip permutation test over subjects"
            if self.p_method == "exact"
            else f"Monte Carlo sign-flip permutation test over subjects ({self.config.permutations} flips)"
        )
        p = f"{test} p = {self.p_value:.3g}"
        if self.p_adjusted is not None:
            p += f", Holm-adjusted over {self.adjusted_over} comparisons p = {self.p_adjusted:.3g}"
        detail = (
            f"{counts}; {discordant}; {subjects}: {self.subjects_a_better} favour {self.a}, "
            f"{self.subjects_b_better} favour {self.b}, {neither} neither; {p}; sign test over subjects "
            f"p = {self.p_sign:.3g}; {self.config.confidence:.0%} bootstrap interval of the difference "
            f"[{self.ci_low:+.1f}, {self.ci_high:+.1f}] levels, resampling the {subjects}"
        )
        if self.verdict == "no significant difference":
            return f"No significant difference between {self.a} and {self.b} ({detail})."
        return f"{self.a} is significantly {self.verdict} than {self.b} ({detail})."


def sign_test_p(a_only: int, b_only: int) -> float:
    """Exact two-sided sign test: P(a split at least as uneven as `a_only` : `b_only` | p = 1/2)."""
    n = a_only + b_only
    if n == 0:
        return 1.0
    k = min(a_only, b_only)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def sign_flip_p(
    differences: Sequence[int] | Int64Array,
    *,
    max_exact: int = 20,
    permutations: int = 100_000,
    seed: int = 0,
) -> tuple[float, PermutationMethod]:
    """Two-sided sign-flip permutation test of paired differences (one per subject): the share of sign
    flips whose |Σ| is at least the observed |Σ|, and whether it was 'exact' (all 2^n flips of the n
    non-zero differences, n ≤ `max_exact`) or 'monte carlo' (`permutations` random flips, p = (1 + hits) /
    (1 + permutations))."""
    d = np.asarray(differences, dtype=np.int64)
    d = d[d != 0]
    observed = abs(int(d.sum()))
    if d.size == 0:
        return 1.0, "exact"
    if d.size <= max_exact:
        totals = np.zeros(1, dtype=np.int64)
        for value in d:  # every signed sum: 2^n of them
            totals = np.concatenate((totals + value, totals - value))
        return float(np.count_nonzero(np.abs(totals) >= observed)) / float(totals.size), "exact"
    rng = np.random.default_rng([seed, 1])
    hits = 0
    for start in range(0, permutations, 4096):
        rows = min(permutations, start + 4096) - start
        signs = rng.integers(0, 2, size=(rows, d.size), dtype=np.int64) * 2 - 1
        hits += int(np.count_nonzero(np.abs(signs @ d) >= observed))
    return (1.0 + hits) / (1.0 + permutations), "monte carlo"


def holm(p_values: Sequence[float], *, family_size: int | None = None) -> list[float]:
    """Holm–Bonferroni adjusted p-values, in the order given: the k-th smallest p times (m − k + 1), made
    monotone (never below the adjusted p of a smaller one) and capped at 1. Reject at level α where the
    adjusted p < α (controls the family-wise error rate at α).

    `family_size` (≥ len(p_values)) is the number of comparisons planned when only some have been made (a
    report written as a study runs): the missing ones count as p = 1, so the values are already adjusted
    for the whole planned family; they can only go down as the remaining comparisons come in."""
    m = len(p_values) if family_size is None else family_size
    if m < len(p_values):
        raise InputError(f"family_size {family_size} is smaller than the {len(p_values)} p-values given")
    for p in p_values:
        if not 0.0 <= p <= 1.0:  # NaN fails too
            raise InputError(f"p-values must lie in [0, 1], not {p}")
    order = sorted(range(len(p_values)), key=lambda i: p_values[i])
    adjusted = [1.0] * len(p_values)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        adjusted[i] = running
    return adjusted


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
    """Compare two methods' scores of the same sessions, subject by subject (the module docstring).

    `subjects` maps session → subject (a session missing from it is its own subject). Both methods must
    score exactly the same (session, level) pairs. Not Holm-adjusted (see `adjust_holm`)."""
    config = config or CompareConfig()
    config.check()
    out_a, out_b = level_outcomes(a), level_outcomes(b)
    if set(out_a) != set(out_b):
        only = sorted(set(out_a) ^ set(out_b))[:3]
        raise InputError(f"{names[0]} and {names[1]} were scored on different levels, e.g. {only}")
    keys = sorted(out_a)
    wins_a = np.array([out_a[k] for k in keys], dtype=bool)
    wins_b = np.array([out_b[k] for k in keys], dtype=bool)
    a_only = int(np.sum(wins_a & ~wins_b))
    b_only = int(np.sum(wins_b & ~wins_a))
    mapping = subjects or {}
    per_subject: dict[str, int] = {}
    for key, x, y in zip(keys, wins_a, wins_b, strict=True):
        subject = mapping.get(key[0], key[0])
        per_subject[subject] = per_subject.get(subject, 0) + int(x) - int(y)
    d = np.array([per_subject[s] for s in sorted(per_subject)], dtype=np.int64)
    low, high = _bootstrap_interval(d, config)
    p, method = sign_flip_p(
        d, max_exact=config.max_exact_subjects, permutations=config.permutations, seed=config.seed
    )
    up, down = int(np.sum(d > 0)), int(np.sum(d < 0))
    comparison = PairedComparison(
        a=names[0],
        b=names[1],
        n_pairs=len(keys),
        a_correct=int(wins_a.sum()),
        b_correct=int(wins_b.sum()),
        a_only=a_only,
        b_only=b_only,
        n_subjects=len(per_subject),
        subjects_a_better=up,
        subjects_b_better=down,
        p_value=p,
        p_method=method,
        p_sign=sign_test_p(up, down),
        ci_low=low,
        ci_high=high,
        config=config,
        verdict="tie",
        subject_differences={s: per_subject[s] for s in sorted(per_subject)},
    )
    return replace(comparison, verdict=decide(comparison))


def decide(c: PairedComparison) -> Verdict:
    """The verdict the numbers of `c` support (the module docstring), on `c.p_verdict`."""
    if c.n_pairs == 0:
        return "insufficient data"
    if c.a_only == c.b_only == 0:
        return "tie"
    if c.n_subjects < c.config.min_subjects:
        return "insufficient data"
    if c.difference != 0 and c.p_verdict < c.config.alpha and (c.ci_low > 0 or c.ci_high < 0):
        return "better" if c.difference > 0 else "worse"
    return "no significant difference"


def adjust_holm(
    comparisons: Sequence[PairedComparison], *, family_size: int | None = None
) -> list[PairedComparison]:
    """Copies of `comparisons` with `p_adjusted` (Holm over all of them, from their unadjusted p-values, so
    adjusting again replaces an earlier adjustment) and the verdict drawn on it. `family_size`: see
    `holm`."""
    adjusted = holm([c.p_value for c in comparisons], family_size=family_size)
    m = len(comparisons) if family_size is None else family_size
    out = []
    for c, p in zip(comparisons, adjusted, strict=True):
        copy = replace(c, p_adjusted=p, adjusted_over=m)
        out.append(replace(copy, verdict=decide(copy)))
    return out


def _bootstrap_interval(per_subject: Int64Array, config: CompareConfig) -> tuple[float, float]:
    """Percentile interval of the summed difference over subjects resampled with replacement."""
    n = len(per_subject)
    if n == 0:
        return 0.0, 0.0
    rng = np.random.default_rng(config.seed)
    totals = np.empty(config.resamples, dtype=np.int64)
    for start in range(0, config.resamples, 1000):
        stop = min(config.resamples, start + 1000)
        picks = rng.integers(0, n, size=(stop - start, n))
        totals[start:stop] = per_subject[picks].sum(axis=1)
    tail = (1.0 - config.confidence) / 2.0
    low, high = np.quantile(totals, [tail, 1.0 - tail])
    return float(low), float(high)


def claim_conclusion(comparisons: Sequence[PairedComparison]) -> str:
    """What fusion-against-single-modality comparisons (A = fusion) support, from their verdicts as they
    stand (Holm-adjusted or not): significantly better than all; significantly worse than one (the claim
    fails); tied with all (identical per level: nothing tells them apart); too few subjects for a verdict;
    or no significant difference from at least one."""
    if not comparisons:
        raise InputError("a claim needs at least one comparison")
    fusion = comparisons[0].a
    verdicts = {c.b: c.verdict for c in comparisons}
    adjusted = {c.adjusted_over for c in comparisons if c.adjusted_over is not None}
    holm_note = f" (p Holm-adjusted over {max(adjusted)} comparisons)" if adjusted else ""
    worse = [s for s, v in verdicts.items() if v == "worse"]
    insufficient = [c for c in comparisons if c.verdict == "insufficient data"]
    if worse:
        return (
            f"{fusion} is significantly worse than {' and '.join(worse)}{holm_note}: the claim fails on "
            "these data."
        )
    if all(v == "better" for v in verdicts.values()):
        return f"{fusion} is significantly better than every single modality{holm_note}."
    if all(v == "tie" for v in verdicts.values()):
        return (
            f"{fusion} ties with {' and '.join(verdicts)} (identical per-level results): the data cannot "
            "tell the methods apart, so they neither support nor refute the claim."
        )
    parts = "; ".join(f"{v} against {s}" for s, v in verdicts.items())
    if insufficient:
        n = min(c.n_subjects for c in insufficient)
        need = insufficient[0].config.min_subjects
        return (
            f"{fusion}: {parts}. Only {n} subject{'s' if n != 1 else ''} (at least {need} are needed for a "
            "verdict): the data neither support nor refute the claim."
        )
    return f"{fusion}: {parts}{holm_note}. No significant evidence that it is worse than either."


def fusion_claim(
    by_method: Mapping[str, Sequence[SessionScores]],
    *,
    subjects: Mapping[str, str] | None = None,
    config: CompareConfig | None = None,
    fusion: str = "Fusion",
    singles: tuple[str, ...] = ("Force", "US"),
    adjust: bool = True,
) -> tuple[list[PairedComparison], str]:
    """Fusion against each single modality, and the conclusion those comparisons support.

    The paper's claim is that fusion is at least as good as the better single modality (`claim_conclusion`
    says which outcome the data give). With `adjust` the comparisons are Holm-adjusted among themselves; a
    study that makes several claims (seeds, test sets, families) passes ``adjust=False`` and adjusts every
    comparison of the study together with `adjust_claims`."""
    comparisons = [
        compare_methods(by_method[fusion], by_method[s], names=(fusion, s), subjects=subjects, config=config)
        for s in singles
    ]
    if adjust:
        comparisons = adjust_holm(comparisons)
    return comparisons, claim_conclusion(comparisons)


def adjust_claims(
    claims: Mapping[K, Sequence[PairedComparison]], *, family_size: int | None = None
) -> dict[K, tuple[list[PairedComparison], str]]:
    """Holm over every comparison of every claim of a study together (`adjust_holm`), and each claim's
    conclusion drawn again on the adjusted verdicts; keyed as `claims`. `family_size`: the comparisons the
    whole study will make, when only some are done (see `holm`)."""
    keys = list(claims)
    flat = [c for k in keys for c in claims[k]]
    adjusted = adjust_holm(flat, family_size=family_size)
    out: dict[K, tuple[list[PairedComparison], str]] = {}
    start = 0
    for k in keys:
        part = adjusted[start : start + len(claims[k])]
        start += len(claims[k])
        out[k] = (part, claim_conclusion(part))
    return out

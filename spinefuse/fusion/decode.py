"""Anatomically valid levels: constrained (Viterbi) decoding of per-sample class probabilities.

The lumbar levels come in one order, once each. A scan from the sacrum cranially passes the chain of
states (`CHAIN`, classes of the `levels` label scheme)

    before (background, sacrum) → L5 → gap → L4 → gap → L3 → gap → L2 → gap → L1 → after (background)

and the decoder finds the most probable path through that chain (a left-to-right hidden Markov model whose
states are the chain positions; transitions only stay or advance to the next position). The path may
start and end at any state, so a partial scan (one that starts in L4, or ends before L1) decodes as the
part of the chain it covered. Every level then appears at most once, in order, never overlapping another.

Durations (semi-Markov by state expansion): each level and gap position is expanded into `m` sub-states
in a row, so that a run lasts at least `m` samples; the last sub-state loops on itself with the
probability that gives the run a geometric tail whose mean reaches the typical (median) length. `m` is
`DecodeConfig.min_fraction` × the 5th percentile of the labelled lengths (`Durations`, learned from the
training labels by `learn_durations` and stored in the localiser's sidecar). A path may begin or end in
any sub-state, so the first and last run of a scan may be shorter (they were cut by the scan's ends).
The background positions ('before', 'after') have no duration model: any length, no penalty.

Emissions: log of the network's probability of the state's class. With `divide_by_priors` (default) the
probability is divided by the class's frequency in the training labels first: the network's output is a
posterior p(class | signal), an HMM needs a likelihood p(signal | class), and posterior / prior is that
likelihood up to a factor common to all states (the "scaled likelihood" of hybrid HMM/neural-network
decoders, Bourlard & Morgan 1994). Without it, the classes' frequencies would be counted twice (once by
the network, once by the duration model) and short, rare states (levels) would be under-called. Samples
marked invalid carry no evidence (emission 0 for every state).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from itertools import pairwise
from typing import Any, ClassVar, NamedTuple

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..checks import check_option
from ..config import Config
from ..errors import ConfigError, InputError
from ..io.session import Labels
from ..levels.scheme import BACKGROUND, GAP, LEVEL_CLASSES, LEVELS, N_CLASSES, lumbar_extents

CHAIN: tuple[int, ...] = (
    BACKGROUND,
    *[c for level in LEVELS for c in (GAP, LEVEL_CLASSES[level])][1:],
    BACKGROUND,
)
"""Class of each chain position: before, L5, gap, L4, gap, L3, gap, L2, gap, L1, after."""
CHAIN_NAMES: tuple[str, ...] = (
    "before",
    *(n for a, b in pairwise(LEVELS) for n in (a, f"gap {a}-{b}")),
    LEVELS[-1],
    "after",
)
"""Name of each chain position."""


class LengthStats(NamedTuple):
    """Lengths along the scan [mm] of one kind of run (level or gap): 5th percentile, median, count."""

    low_mm: float
    typical_mm: float
    n: int


def _stats(values: list[float], default: LengthStats) -> LengthStats:
    if not values:
        return default
    arr = np.asarray(values, dtype=np.float64)
    return LengthStats(float(np.percentile(arr, 5)), float(np.median(arr)), len(values))


@dataclass(frozen=True)
class Durations(Config):
    """Typical lengths [mm] of the level and gap runs, and where they come from (recorded under
    ``level_mm`` and ``gap_mm``)."""

    DICT_RENAME: ClassVar[Mapping[str, str]] = {"level": "level_mm", "gap": "gap_mm"}

    level: LengthStats
    gap: LengthStats
    source: str

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any] | None) -> Durations:
        """From `to_dict`'s form; `DEFAULT_DURATIONS` when `doc` is None (a sidecar older than them)."""
        if doc is None:
            return DEFAULT_DURATIONS
        try:
            level, gap = (LengthStats(**doc[k]) for k in ("level_mm", "gap_mm"))
        except (KeyError, TypeError) as exc:
            raise ConfigError(f"unusable duration statistics {dict(doc)!r} ({exc})") from exc
        return cls(level, gap, str(doc.get("source", "")))


DEFAULT_DURATIONS = Durations(
    LengthStats(15.0, 18.5, 0),
    LengthStats(10.0, 17.0, 0),
    "default (sidecar without learned durations): lumbar spinous processes 15-22 mm long, 30-45 mm apart "
    "(standard anatomy, see spinefuse.sim.anatomy), so gaps of about 10-30 mm",
)
"""Durations used when a localiser's sidecar has none (trained before they were learned)."""


def learn_durations(labels: Iterable[Labels]) -> Durations:
    """Level lengths (end − start) and gap lengths (between two labelled neighbours in the chain, e.g. L5
    and L4) [mm] of the labelled sessions; `DEFAULT_DURATIONS`' value for a kind with no example."""
    level: list[float] = []
    gap: list[float] = []
    n_sessions = 0
    for lab in labels:
        extents = lumbar_extents(lab)
        n_sessions += 1
        level += [end - start for _, start, end in extents]
        for a, b in pairwise(extents):
            if LEVELS.index(b[0]) == LEVELS.index(a[0]) + 1:
                gap.append(b[1] - a[2])
    return Durations(
        _stats(level, DEFAULT_DURATIONS.level),
        _stats(gap, DEFAULT_DURATIONS.gap),
        f"training labels ({n_sessions} sessions)",
    )


def class_priors(classes: Iterable[npt.ArrayLike]) -> FloatArray:
    """Frequency of each class over the labelled samples (negative classes are unlabelled and skipped),
    with one extra count per class so that no prior is 0."""
    counts = np.ones(N_CLASSES, dtype=np.float64)
    for seq in classes:
        c = np.asarray(seq, dtype=np.int64)
        c = c[(c >= 0) & (c < N_CLASSES)]
        counts += np.bincount(c, minlength=N_CLASSES)
    out: FloatArray = counts / counts.sum()
    return out


_DECODE_PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "strict": {"min_fraction": 1.0},
    "posteriors": {"divide_by_priors": False},
}


@dataclass(frozen=True)
class DecodeConfig(Config):
    """Settings of the constrained decoding (see the module docstring)."""

    min_fraction: float = 0.5
    """Minimum run length of a level or gap, as a fraction of the 5th percentile of the learned lengths
    (below 1 leaves room for scans whose spacing is smaller than the training's)."""
    divide_by_priors: bool = True
    """Divide the probabilities by the training class frequencies (scaled likelihoods)."""
    prob_floor: float = 1e-6
    """Probabilities are clipped below at this before the log."""
    max_substates: int = 64
    """Upper bound on the sub-states of one chain position (caps the minimum run length in samples)."""

    PRESETS: ClassVar[tuple[str, ...]] = ("default", "strict", "posteriors")

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_fraction <= 2.0:
            raise ConfigError(f"min_fraction must lie in [0, 2], got {self.min_fraction}")
        if not 0.0 < self.prob_floor < 1.0 or self.max_substates < 1:
            raise ConfigError("prob_floor must lie in (0, 1) and max_substates be at least 1")

    @classmethod
    def preset(cls, name: str) -> DecodeConfig:
        """`default`; `strict`: runs at least the 5th percentile of the learned lengths; `posteriors`: the
        network's probabilities as they are (no division by the class priors)."""
        check_option("decoding preset", name, cls.PRESETS)
        return cls(**_DECODE_PRESETS[name])


class Decoded(NamedTuple):
    """The decoded path: a class per sample and its chain position (index into `CHAIN`) per sample."""

    classes: Int64Array
    chain: Int64Array


class _Expanded(NamedTuple):
    position: Int64Array  # chain position of each sub-state
    prev: Int64Array  # predecessor sub-state (-1 for none)
    enter: FloatArray  # log probability of the move prev -> this sub-state
    stay: FloatArray  # log probability of the self-loop (-inf where there is none)


def _expand(durations: Durations, step_mm: float, config: DecodeConfig) -> _Expanded:
    position: list[int] = []
    prev: list[int] = []
    enter: list[float] = []
    stay: list[float] = []
    exit_prev = 0.0
    for k, cls in enumerate(CHAIN):
        if cls == BACKGROUND:
            m, p_stay, p_exit = 1, 0.0, 0.0  # no duration model: any length, free
        else:
            stats = durations.gap if cls == GAP else durations.level
            m = int(np.clip(round(config.min_fraction * stats.low_mm / step_mm), 1, config.max_substates))
            tail = max(2.0, stats.typical_mm / step_mm - m + 1.0)  # mean samples spent in the last sub-state
            p_stay, p_exit = float(np.log1p(-1.0 / tail)), float(-np.log(tail))
        for j in range(m):
            position.append(k)
            prev.append(len(position) - 2)
            enter.append(exit_prev if j == 0 else 0.0)
            stay.append(p_stay if j == m - 1 else -np.inf)
        exit_prev = p_exit
    return _Expanded(
        np.asarray(position, dtype=np.int64),
        np.asarray(prev, dtype=np.int64),
        np.asarray(enter, dtype=np.float64),
        np.asarray(stay, dtype=np.float64),
    )


def _step_mm(positions_mm: npt.ArrayLike) -> float:
    x = np.asarray(positions_mm, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise InputError(f"grid positions must be a non-empty 1D array [mm], got shape {x.shape}")
    d = np.diff(x)
    if d.size and (not np.all(np.isfinite(d)) or np.any(d <= 0)):
        raise InputError("grid positions [mm] must be finite and strictly increasing")
    return float(np.median(d)) if d.size else 1.0


def decode_levels(
    probabilities: npt.ArrayLike,
    positions_mm: npt.ArrayLike,
    *,
    durations: Durations = DEFAULT_DURATIONS,
    priors: npt.ArrayLike | None = None,
    valid: npt.ArrayLike | None = None,
    config: DecodeConfig | None = None,
) -> Decoded:
    """The most probable valid level sequence of per-sample class probabilities (C×T, `N_CLASSES` rows)
    on the grid `positions_mm` [mm] (its median step converts the durations to samples).

    `priors` (C): class frequencies of the training labels (uniform when None); `valid` (T): samples that
    carry evidence. Ties go to staying in the current state."""
    config = config or DecodeConfig()
    p = np.asarray(probabilities, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] != N_CLASSES or p.shape[1] == 0:
        raise InputError(f"probabilities must be {N_CLASSES}×T with T > 0, got shape {p.shape}")
    n = p.shape[1]
    step = _step_mm(positions_mm)
    if np.asarray(positions_mm).size != n:
        raise InputError(f"{n} samples of probabilities for {np.asarray(positions_mm).size} grid positions")
    log_p = np.log(np.clip(np.nan_to_num(p, nan=0.0), config.prob_floor, 1.0))
    if config.divide_by_priors and priors is not None:
        prior = np.asarray(priors, dtype=np.float64)
        if prior.shape != (N_CLASSES,) or np.any(prior <= 0):
            raise InputError(f"priors must be {N_CLASSES} positive class frequencies, got {prior!r}")
        log_p = log_p - np.log(prior / prior.sum())[:, None]
    if valid is not None:
        ok = np.asarray(valid, dtype=bool)
        if ok.shape != (n,):
            raise InputError(f"valid must have one flag per sample ({n}), got shape {ok.shape}")
        log_p = np.where(ok[None, :], log_p, 0.0)
    ex = _expand(durations, step, config)
    chain_cls = np.asarray(CHAIN, dtype=np.int64)
    emis = log_p[chain_cls[ex.position]]  # S×T
    has_prev = ex.prev >= 0
    prev = np.where(has_prev, ex.prev, 0)
    back = np.zeros((n, ex.position.size), dtype=np.bool_)  # True: came from prev (advanced)
    delta = emis[:, 0].copy()  # the path may start in any sub-state
    for t in range(1, n):
        keep = delta + ex.stay
        move = np.where(has_prev, delta[prev] + ex.enter, -np.inf)
        advanced = move > keep
        back[t] = advanced
        delta = np.where(advanced, move, keep) + emis[:, t]
    s = int(np.argmax(delta))  # ... and end in any sub-state
    path = np.empty(n, dtype=np.int64)
    for t in range(n - 1, -1, -1):
        path[t] = s
        if t and back[t, s]:
            s = int(ex.prev[s])
    chain = ex.position[path]
    return Decoded(chain_cls[chain], chain)

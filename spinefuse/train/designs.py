"""Choosing the fusion design on validation (`fusion.designs`): fit the pooling designs, score every design.

The validation sequences are taken as they are and with one input degraded where the signal check cannot
see it, since fusion must hold up where one modality stops being informative (`PERTURBATIONS`):

- `force noisy`, `us noisy`: white noise of the channel's own standard deviation added (SNR 1), as a
  weak pattern on an appearance or a contact the models never saw;
- `force segment`, `us segment`: the middle third of the channel replaced by its mean (a stretch with no
  pattern, as when the probe loses contact or the frames go dark).

An input removed as a whole is not among them: the signal check finds it uninformative and fusion gives
the other modality's localiser (`analyze.locate_levels`), whatever the design; the `early-dropout`
network is still trained for it (`train.fusion.corrupt_input`).

The late pool's weights and the gate's parameters minimise the mean negative log-likelihood of the labelled
valid samples over all of these (grid search, deterministic). Each design is then scored by the levels
it gets right after decoding (abstained levels count as not found, `evaluate.levels`) summed over the
same sequences; the most wins, ties go to the lower negative log-likelihood. Only validation sessions are
used; the test sessions stay untouched.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..arrays import BoolArray, Float32Array, FloatArray
from ..errors import ConfigError
from ..evaluate.levels import score_session
from ..fusion.designs import (
    DESIGNS,
    PROB_FLOOR,
    DesignName,
    FusionDesign,
    gate_of,
    pool_gated,
    pool_late,
    reliability,
)
from ..fusion.localiser import LocaliseConfig, Localiser, load_localiser, localisation_of
from ..fusion.sequence import Sequence1D
from ..levels.scheme import TRUSTED_FIRST, Method

LATE_GRID = np.round(np.arange(0.0, 2.01, 0.25), 2)
"""Exponents tried for each modality in the late pool."""
GATE_BIAS_GRID = np.round(np.arange(-3.0, 3.01, 0.5), 2)
GATE_SLOPE_GRID = np.array([0.0, 1.0, 2.0, 4.0, 6.0, 8.0, 12.0, 16.0, 20.0, 25.0, 30.0, 40.0, 60.0, 80.0])
"""Slopes tried for the gate (on the reliability difference, which lies in [-1, 1])."""


def _noisy(values: Float32Array, valid: BoolArray) -> Float32Array:
    out = values.copy()
    idx = np.flatnonzero(valid)
    if idx.size > 1:
        noise = np.random.default_rng(0).normal(0.0, float(np.std(values[idx])), idx.size)
        out[idx] = values[idx] + noise.astype(np.float32)
    return out


def _flatten_middle(values: Float32Array, valid: BoolArray) -> Float32Array:
    out = values.copy()
    idx = np.flatnonzero(valid)
    if idx.size > 2:
        middle = idx[idx.size // 3 : 2 * idx.size // 3]
        out[middle] = float(np.mean(values[idx]))
    return out


def _perturb(seq: Sequence1D, channel: int, how: Callable[[Float32Array, BoolArray], Any]) -> Sequence1D:
    inputs = seq.inputs.copy()
    inputs[channel] = how(inputs[channel], seq.valid)
    return replace(seq, inputs=inputs)


PERTURBATIONS: dict[str, Callable[[Sequence1D], Sequence1D]] = {
    "as recorded": lambda s: s,
    "force noisy": lambda s: _perturb(s, 0, _noisy),
    "us noisy": lambda s: _perturb(s, 1, _noisy),
    "force segment": lambda s: _perturb(s, 0, _flatten_middle),
    "us segment": lambda s: _perturb(s, 1, _flatten_middle),
}


class Posteriors(NamedTuple):
    """The calibrated posteriors (C×T) every design is built from, on one (perturbed) validation sequence."""

    perturbation: str
    seq: Sequence1D
    force: FloatArray
    us: FloatArray
    early: FloatArray | None
    early_dropout: FloatArray | None


def _nll(q: FloatArray, seqs: Sequence[Posteriors]) -> float:
    total, n = 0.0, 0
    for post, probs in zip(seqs, _split(q, seqs), strict=True):
        keep = post.seq.valid & (post.seq.classes >= 0)
        y = post.seq.classes[keep]
        total += float(-np.log(np.clip(probs[:, keep][y, np.arange(y.size)], PROB_FLOOR, None)).sum())
        n += int(y.size)
    return total / max(n, 1)


def _split(q: FloatArray, seqs: Sequence[Posteriors]) -> list[FloatArray]:
    bounds = np.cumsum([0, *(p.seq.positions_mm.size for p in seqs)])
    return [q[:, bounds[i] : bounds[i + 1]] for i in range(len(seqs))]


def fit_late(posteriors: Sequence[Posteriors]) -> tuple[tuple[float, float], float]:
    """The late pool's (w_force, w_us) over `LATE_GRID`² with the lowest validation NLL, and that NLL."""
    p_force = np.concatenate([p.force for p in posteriors], axis=1)
    p_us = np.concatenate([p.us for p in posteriors], axis=1)
    best: tuple[float, tuple[float, float]] = (np.inf, (1.0, 1.0))
    for w_force in LATE_GRID:
        for w_us in LATE_GRID:
            if w_force == 0 and w_us == 0:
                continue
            nll = _nll(pool_late(p_force, p_us, (float(w_force), float(w_us))), posteriors)
            best = min(best, (nll, (float(w_force), float(w_us))))
    return best[1], best[0]


def fit_gate(posteriors: Sequence[Posteriors]) -> tuple[tuple[float, float], float]:
    """The gate's (bias, slope) over `GATE_BIAS_GRID` × `GATE_SLOPE_GRID` with the lowest validation NLL."""
    p_force = np.concatenate([p.force for p in posteriors], axis=1)
    p_us = np.concatenate([p.us for p in posteriors], axis=1)
    r_force = np.concatenate([reliability(p.force, p.seq.positions_mm) for p in posteriors])
    r_us = np.concatenate([reliability(p.us, p.seq.positions_mm) for p in posteriors])
    best: tuple[float, tuple[float, float]] = (np.inf, (0.0, 4.0))
    for a in GATE_BIAS_GRID:
        for b in GATE_SLOPE_GRID:
            g = gate_of(r_force, r_us, (float(a), float(b)))
            best = min(best, (_nll(pool_gated(p_force, p_us, g), posteriors), (float(a), float(b))))
    return best[1], best[0]


def validation_posteriors(
    localisers: Mapping[Method, Localiser], val: Sequence[Sequence1D], dropout: Localiser | None = None
) -> list[Posteriors]:
    """Every design's inputs on every validation sequence under every perturbation."""
    for needed in ("force", "us", "fusion"):
        if needed not in localisers:
            raise ConfigError(f"choosing a fusion design needs the {needed} localiser")
    out = []
    for seq in val:
        for name, perturb in PERTURBATIONS.items():
            s = perturb(seq)

            def calibrated(loc: Localiser, s: Sequence1D = s) -> FloatArray:
                return loc.probabilities(s, loc.temperature)

            out.append(
                Posteriors(
                    name,
                    s,
                    calibrated(localisers["force"]),
                    calibrated(localisers["us"]),
                    calibrated(localisers["fusion"]),
                    None if dropout is None else calibrated(dropout),
                )
            )
    return out


def _probabilities(design: FusionDesign, post: Posteriors) -> FloatArray | None:
    if design.name == "early":
        return post.early
    if design.name == "early-dropout":
        return post.early_dropout
    if design.name == "late":
        return pool_late(post.force, post.us, design.weights)
    g = gate_of(
        reliability(post.force, post.seq.positions_mm),
        reliability(post.us, post.seq.positions_mm),
        design.gate,
    )
    return pool_gated(post.force, post.us, g)


def correct_levels(
    design: FusionDesign, posteriors: Sequence[Posteriors], reference: Localiser
) -> dict[str, int]:
    """Levels decoded right (abstained = not found) per perturbation, with `reference`'s durations and
    class priors (every localiser of a bundle learnt them from the same labels)."""
    config = LocaliseConfig()
    out: dict[str, int] = {}
    for post in posteriors:
        probs = _probabilities(design, post)
        if probs is None or post.seq.labels is None:
            continue
        loc = localisation_of(
            "fusion",
            probs,
            post.seq,
            durations=reference.durations,
            priors=reference.class_priors,
            config=config,
        )
        declined = [n for n, est in loc.levels.items() if est.abstained]
        scores = score_session(loc.classes, post.seq.positions_mm, post.seq.labels, abstained=declined)
        out[post.perturbation] = out.get(post.perturbation, 0) + scores.n_correct
    return out


def choose_design(
    localisers: Mapping[Method, Localiser],
    val: Sequence[Sequence1D],
    *,
    dropout: Localiser | None = None,
    dropout_checkpoint: str | None = None,
) -> FusionDesign:
    """Fit the pooling designs and pick the design with the most validation levels right (module docstring);
    the returned design records every candidate's figures."""
    if not val or any(s.labels is None for s in val):
        raise ConfigError("choosing a fusion design needs labelled validation sequences")
    posteriors = validation_posteriors(localisers, val, dropout)
    weights, late_nll = fit_late(posteriors)
    gate, gate_nll = fit_gate(posteriors)
    kept = dropout_checkpoint if dropout is not None else None  # the bundle keeps it, whichever is chosen
    # every candidate carries every fitted parameter, so that the bundle can run any design as validated
    fitted = FusionDesign("early", weights=weights, gate=gate, checkpoint=kept)
    names: list[DesignName] = ["early", "late", "gated"]
    if dropout is not None:
        names.append("early-dropout")
    candidates = {name: replace(fitted, name=name) for name in names}
    figures: dict[DesignName, Any] = {}
    for name in DESIGNS:
        if name not in candidates:
            continue
        design = candidates[name]
        probs = [_probabilities(design, p) for p in posteriors]
        nll = {"late": late_nll, "gated": gate_nll}.get(name)
        if nll is None:
            nll = _nll(np.concatenate([p for p in probs if p is not None], axis=1), posteriors)
        correct = correct_levels(design, posteriors, localisers["force"])
        figures[name] = {"correct_levels": sum(correct.values()), "by_perturbation": correct, "nll": nll}
    n_levels = sum(len(s.labels.levels) for s in val if s.labels is not None) * len(PERTURBATIONS)
    chosen = max(figures, key=lambda n: (figures[n]["correct_levels"], -figures[n]["nll"]))
    validation = {
        "sessions": [s.session_id for s in val],
        "perturbations": list(PERTURBATIONS),
        "labelled_levels": n_levels,
        "rule": "most validation levels right (abstained = not found), then the lowest NLL",
        "candidates": figures,
    }
    return replace(candidates[chosen], validation=validation)


DROPOUT_CHECKPOINT = "fusion_dropout"
"""File stem of the `early-dropout` fusion network beside the other localisers (in a bundle too)."""


def choose_folder_design(work: Path, val: Sequence[Sequence1D]) -> FusionDesign:
    """`choose_design` for the localisers trained into `work` (`<variant>.safetensors` and the
    early-dropout network `DROPOUT_CHECKPOINT`), on the validation sequences `val`."""
    loaded = {v: load_localiser(work / f"{v}.safetensors") for v in TRUSTED_FIRST}
    dropout = work / f"{DROPOUT_CHECKPOINT}.safetensors"
    return choose_design(loaded, val, dropout=load_localiser(dropout), dropout_checkpoint=dropout.name)


def design_summary(design: FusionDesign) -> str:
    """One line per candidate: its validation levels right and NLL, the chosen one marked."""
    figures = design.validation.get("candidates", {})
    total = design.validation.get("labelled_levels", 0)
    lines = []
    for name, fig in figures.items():
        mark = " (chosen)" if name == design.name else ""
        lines.append(f"{name}: {fig['correct_levels']}/{total} levels, NLL {fig['nll']:.3f}{mark}")
    return "\n".join(lines)

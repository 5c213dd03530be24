"""Choosing the fusion design on validation: perturbations, the fitted pool and the chosen design."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.fusion.localiser import Localiser
from spinefuse.fusion.sequence import make_sequence
from spinefuse.io import Labels
from spinefuse.io.session import LevelSegment
from spinefuse.models.checkpoint import LocaliserSidecar
from spinefuse.train.designs import PERTURBATIONS, choose_design, fit_gate, fit_late, validation_posteriors

LEVELS = {
    "L5": (20.0, 40.0),
    "L4": (60.0, 80.0),
    "L3": (100.0, 120.0),
    "L2": (140.0, 160.0),
    "L1": (180.0, 200.0),
}


def _reader(channel: int, scale: float) -> Any:
    """A network that reads its class off input `channel` (which carries the class index / 10): logits
    `scale` × one-hot where the input is such a code, all 0 (a uniform posterior) where it is not."""

    def network(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        code = x[0, channel] * 10
        cls = np.clip(np.rint(code).astype(int), 0, 6)
        logits = np.zeros((1, 7, x.shape[2]), dtype=np.float32)
        logits[0, cls, np.arange(x.shape[2])] = scale * (np.abs(code - np.rint(code)) < 0.05)
        return logits[None]

    return network


def _localiser(variant: str, channel: int, scale: float) -> Localiser:
    return Localiser(_reader(channel, scale), variant, LocaliserSidecar(variant, {}), "", Path(variant))  # type: ignore[arg-type]


def _truth_readers() -> dict[str, Localiser]:
    """Force-only, US-only and fusion localisers, each reading its classes off the first channel it is given
    (`_reader`, logits 4 × one-hot): its own signal for a single modality, force for the fusion network."""
    return {v: _localiser(v, 0, 4.0) for v in ("force", "us", "fusion")}


def _sequence(name: str) -> Any:
    positions = np.arange(0.0, 221.0)
    labels = Labels(tuple(LevelSegment(k, a, b) for k, (a, b) in LEVELS.items()))
    seq = make_sequence(name, "S", positions, np.zeros(221), np.zeros(221), np.ones(221, bool), labels)
    code = seq.classes.astype(np.float32) / 10
    seq.inputs[0], seq.inputs[1] = code, code  # both signals carry the truth
    return seq


def test_perturbations_add_noise_or_flatten_one_input() -> None:
    seq = _sequence("a")
    noisy = PERTURBATIONS["us noisy"](seq)
    assert np.array_equal(noisy.inputs[0], seq.inputs[0])
    assert np.std(noisy.inputs[1] - seq.inputs[1]) == pytest.approx(np.std(seq.inputs[1]), rel=0.15)
    flat = PERTURBATIONS["us segment"](seq)
    assert np.ptp(flat.inputs[1][73:147]) == 0 and np.array_equal(flat.inputs[1][:73], seq.inputs[1][:73])
    assert np.array_equal(PERTURBATIONS["as recorded"](seq).inputs, seq.inputs)


def test_late_pool_weights_the_informative_modality_more() -> None:
    # force reads the truth; US reads a channel of noise codes, confidently wrong everywhere
    localisers = _truth_readers()
    val = [_sequence("a"), _sequence("b")]
    for k, seq in enumerate(val):
        seq.inputs[1] = np.random.default_rng(k).integers(0, 7, seq.inputs.shape[1]) / 10
    posts = validation_posteriors(localisers, val)  # type: ignore[arg-type]
    assert [p.perturbation for p in posts] == list(PERTURBATIONS) * 2
    (w_force, w_us), nll = fit_late(posts)
    assert w_force > 0 and w_us == 0 and nll < 1.0


def test_pooling_recovers_where_the_paper_network_relies_on_one_input() -> None:
    # the paper's fusion network reads only force (it learnt to ignore US): where force is noisy or flat
    # it has nothing, while pooling with US keeps the levels
    localisers = _truth_readers()
    val = [_sequence("a"), _sequence("b")]
    design = choose_design(localisers, val)  # type: ignore[arg-type]
    figures = design.validation["candidates"]
    assert set(figures) == {"early", "late", "gated"}
    assert design.name in ("late", "gated")
    assert design.validation["labelled_levels"] == 2 * 5 * len(PERTURBATIONS)
    early, chosen = figures["early"]["by_perturbation"], figures[design.name]["by_perturbation"]
    assert early["as recorded"] == 10 and early["us noisy"] == 10 and early["force noisy"] < 10
    assert all(chosen[p] == 10 for p in PERTURBATIONS)
    assert figures[design.name]["correct_levels"] > figures["early"]["correct_levels"]
    # whichever design is chosen, the record carries both fitted parameter sets
    posts = validation_posteriors(localisers, val)  # type: ignore[arg-type]
    assert design.weights == fit_late(posts)[0] and design.gate == fit_gate(posts)[0]


def test_choosing_needs_labelled_validation() -> None:
    seq = _sequence("a")
    unlabelled = seq.__class__(**{**seq.__dict__, "labels": None})
    with pytest.raises(ConfigError, match="labelled validation"):
        choose_design({"force": _localiser("force", 0, 1.0)}, [unlabelled])  # type: ignore[dict-item]

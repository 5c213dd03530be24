"""How fusion combines force and ultrasound: the designs a bundle can use, and the late ones' arithmetic.

- `early`: the paper's multi-stage TCN reading both signals as two input channels (the bundle's `fusion`
  checkpoint, trained as the paper trains it). Table IV's fusion row.
- `early-dropout`: the same network trained with modality dropout, corrupted inputs and partially
  uninformative segments (`train.fusion.FusionTrainConfig.modality_dropout`), its own checkpoint.
- `late`: log-linear pooling of the calibrated per-modality posteriors of the force and US localisers,
  q(c, t) ∝ p_force(c, t)^w_force · p_us(c, t)^w_us, with the two weights learned on validation.
- `gated`: a per-sample mixture q = g(t) · p_force + (1 − g(t)) · p_us, the gate
  g(t) = σ(a + b · (r_force(t) − r_us(t))) read from each posterior's local reliability r (`reliability`:
  one minus its normalised entropy, averaged over `RELIABILITY_WINDOW_MM`), a and b learned on validation.

The pooled posteriors are decoded like any localiser's (`fusion.localiser.localisation_of`). Which design a
bundle uses is chosen on validation by `train.designs` and recorded in bundle.json (`fusion_design`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, get_args

import numpy as np

from ..arrays import FloatArray
from ..config import Config
from ..errors import ConfigError

DesignName = Literal["early", "early-dropout", "late", "gated"]
DESIGNS: tuple[DesignName, ...] = get_args(DesignName)
PAPER_DESIGN: DesignName = "early"
"""The design of the paper (Table IV's fusion row)."""
RELIABILITY_WINDOW_MM = 30.0
"""Window [mm] of the local reliability: about one vertebral period of the lumbar spine."""
PROB_FLOOR = 1e-6
"""Smallest probability a posterior may give a class before its logarithm is taken."""


@dataclass(frozen=True)
class FusionDesign(Config):
    """The design a bundle fuses with and its learned parameters (bundle.json `fusion_design`; tuples as
    lists)."""

    DICT_LISTS: ClassVar[bool] = True

    name: DesignName = PAPER_DESIGN
    weights: tuple[float, float] = (1.0, 1.0)
    """`late`: the exponents (w_force, w_us) of the log-linear pool."""
    gate: tuple[float, float] = (0.0, 4.0)
    """`gated`: the gate's bias a and slope b on the reliability difference r_force − r_us."""
    checkpoint: str | None = None
    """The `early-dropout` network's checkpoint, relative to the bundle folder (kept whichever design is
    chosen, so that every design can run); None: the bundle has none."""
    validation: Mapping[str, Any] = field(default_factory=dict)
    """What the choice was made on: the validation sessions, their perturbations and each design's score."""

    def __post_init__(self) -> None:
        if self.name not in DESIGNS:
            raise ConfigError(f"unknown fusion design {self.name!r} (known: {', '.join(DESIGNS)})")

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any] | None) -> FusionDesign:
        """From bundle.json's `fusion_design`; None (a bundle written before designs existed): `early`."""
        if not doc:
            return cls()
        weights, gate = doc.get("weights") or (1.0, 1.0), doc.get("gate") or (0.0, 4.0)
        return cls(
            name=doc.get("name", PAPER_DESIGN),
            weights=(float(weights[0]), float(weights[1])),
            gate=(float(gate[0]), float(gate[1])),
            checkpoint=doc.get("checkpoint"),
            validation=dict(doc.get("validation") or {}),
        )

    @property
    def pools(self) -> bool:
        """Whether the design combines the single-modality posteriors (late, gated) rather than running a
        network of its own."""
        return self.name in ("late", "gated")


def reliability(
    probs: FloatArray, positions_mm: FloatArray, window_mm: float = RELIABILITY_WINDOW_MM
) -> FloatArray:
    """Per-sample reliability [0, 1] of a posterior C×T: one minus its entropy divided by log C (1: all mass
    on one class, 0: uniform), averaged over a centred window of `window_mm` [mm] of the grid."""
    p = np.clip(np.asarray(probs, dtype=np.float64), PROB_FLOOR, 1.0)
    p = p / p.sum(axis=0, keepdims=True)
    sharp = 1.0 - (-(p * np.log(p)).sum(axis=0)) / np.log(p.shape[0])
    step = float(np.median(np.diff(positions_mm))) if len(positions_mm) > 1 else 1.0
    half = max(int(window_mm / max(step, 1e-9)) // 2, 0)
    if half == 0 or sharp.size == 0:
        return np.asarray(sharp, dtype=np.float64)
    padded = np.concatenate([[0.0], np.cumsum(sharp)])
    idx = np.arange(sharp.size)
    lo, hi = np.clip(idx - half, 0, sharp.size), np.clip(idx + half + 1, 0, sharp.size)
    out: FloatArray = (padded[hi] - padded[lo]) / (hi - lo)
    return out


def pool_late(p_force: FloatArray, p_us: FloatArray, weights: tuple[float, float]) -> FloatArray:
    """Log-linear pool of two posteriors C×T: ∝ p_force^w_force · p_us^w_us, normalised per sample."""
    w_force, w_us = weights
    log_q = w_force * np.log(np.clip(p_force, PROB_FLOOR, 1.0)) + w_us * np.log(
        np.clip(p_us, PROB_FLOOR, 1.0)
    )
    log_q -= log_q.max(axis=0, keepdims=True)
    q = np.exp(log_q)
    out: FloatArray = q / q.sum(axis=0, keepdims=True)
    return out


def gate_of(r_force: FloatArray, r_us: FloatArray, gate: tuple[float, float]) -> FloatArray:
    """The share g(t) ∈ (0, 1) of the force posterior in the gated mixture."""
    a, b = gate
    out: FloatArray = 1.0 / (1.0 + np.exp(-(a + b * (r_force - r_us))))
    return out


def pool_gated(p_force: FloatArray, p_us: FloatArray, g: FloatArray) -> FloatArray:
    """The mixture g · p_force + (1 − g) · p_us of two posteriors C×T with a per-sample gate g (T)."""
    out: FloatArray = g[None, :] * p_force + (1.0 - g[None, :]) * p_us
    return out


def fuse(design: FusionDesign, p_force: FloatArray, p_us: FloatArray, positions_mm: FloatArray) -> FloatArray:
    """The fused posterior C×T of a pooling design (`late` or `gated`)."""
    if design.name == "late":
        return pool_late(p_force, p_us, design.weights)
    if design.name == "gated":
        r_force, r_us = reliability(p_force, positions_mm), reliability(p_us, positions_mm)
        return pool_gated(p_force, p_us, gate_of(r_force, r_us, design.gate))
    raise ConfigError(f"fusion design {design.name!r} runs its own network; it does not pool posteriors")

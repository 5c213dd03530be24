"""Running a trained level localiser (MS-TCN) on a sequence: classes, per-level confidence, reliance.

Per-level confidence: the mean probability of the level's class over its predicted run (last stage).
Reliance (fusion only): each input channel is removed in turn (set to 0 and masked, exactly how a missing
signal enters the network) and the drop in the probability of the predicted class is measured per sample;
the channel whose removal costs more is the one the prediction relied on there. A drop below
`RELIANCE_MIN_DROP` for both channels is reported as 'either' (both alone would give the same answer).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError
from ..evaluate.levels import LEVEL_CLASSES, N_CLASSES, PredictedLevel, predicted_levels
from ..models.checkpoint import load_state
from .sequence import CHANNEL_NAMES, CHANNELS, VARIANTS, Sequence1D, Variant, probabilities

FloatArray = npt.NDArray[np.float64]
RELIANCE_MIN_DROP = 0.05
"""Probability drop [0, 1] below which removing a channel is taken as changing nothing."""


@dataclass(frozen=True, eq=False)
class Localiser:
    """A trained level localiser: the network (eval mode, CPU) and what travels with its weights."""

    module: Any
    variant: Variant
    sidecar: dict[str, Any]
    weights_sha256: str
    path: Path

    def describe(self) -> dict[str, Any]:
        """JSON-ready provenance for reports (no weights)."""
        training = self.sidecar.get("training", {})
        return {
            "variant": self.variant,
            "path": str(self.path),
            "weights_sha256": self.weights_sha256,
            "network": self.sidecar.get("network"),
            "epoch": self.sidecar.get("metrics", {}).get("epoch"),
            "val_correct_levels": self.sidecar.get("metrics", {}).get("val_correct_levels"),
            "trained_on_simulated": training.get("simulated"),
            "signals": self.sidecar.get("signals"),
        }


def load_localiser(path: str | Path) -> Localiser:
    """Load a level-localiser checkpoint (.safetensors + sidecar written by `train.fusion`)."""
    from ..models.mstcn import MSTCN, MSTCNConfig

    state, sidecar = load_state(path)
    weights = Path(path).with_suffix(".safetensors")
    if sidecar.get("kind") != "level-localiser":
        raise ConfigError(f"{weights}: not a level-localiser checkpoint (kind {sidecar.get('kind')!r})")
    variant = sidecar.get("variant")
    if variant not in VARIANTS:
        raise ConfigError(f"{weights}: unknown variant {variant!r} in its sidecar")
    try:
        config = MSTCNConfig(**sidecar["network"])
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{weights}: the sidecar's network description is unusable ({exc})") from exc
    if config.in_channels != len(CHANNELS[variant]) or config.n_classes != N_CLASSES:
        raise ConfigError(
            f"{weights}: network has {config.in_channels} inputs and {config.n_classes} classes; variant "
            f"{variant!r} needs {len(CHANNELS[variant])} and {N_CLASSES}"
        )
    module = MSTCN(config)
    try:
        module.load_state_dict(state)
    except RuntimeError as exc:
        raise ConfigError(f"{weights}: weights do not fit the network in its sidecar ({exc})") from exc
    module.eval()
    return Localiser(module, variant, sidecar, str(sidecar.get("weights_sha256", "")), weights)


class LevelEstimate(NamedTuple):
    """One predicted level: extent and centre along the scan [mm], confidence [0, 1], runs found."""

    level: str
    start_mm: float
    end_mm: float
    centre_mm: float
    confidence: float
    n_runs: int


@dataclass(frozen=True, eq=False)
class Localisation:
    """What one variant predicts for one sequence."""

    variant: Variant
    probabilities: FloatArray
    """Class probabilities C×T (last stage)."""
    classes: npt.NDArray[np.int64]
    levels: dict[str, LevelEstimate]
    runs: dict[str, PredictedLevel]
    reliance: dict[str, FloatArray] | None = None
    """Fusion only: per channel name, the per-sample drop in the predicted class's probability when that
    channel is removed."""

    def trusted(self) -> list[str] | None:
        """Per sample: 'force', 'us' or 'either' (see the module docstring); None for single inputs."""
        if self.reliance is None:
            return None
        force, us = self.reliance["force"], self.reliance["us"]
        out = np.where(force >= us, "force", "us")
        out = np.where(np.maximum(force, us) < RELIANCE_MIN_DROP, "either", out)
        return [str(v) for v in out]

    def level_reliance(self, level: str) -> dict[str, float] | None:
        """Share of the level's predicted run where force / US / either was relied on."""
        trusted, run = self.trusted(), self.runs.get(level)
        if trusted is None or run is None:
            return None
        part = trusted[run.start : run.end]
        return {name: part.count(name) / len(part) for name in ("force", "us", "either")}


def _confidence(probs: FloatArray, run: PredictedLevel) -> float:
    return float(np.mean(probs[LEVEL_CLASSES[run.level], run.start : run.end]))


def _without_channel(seq: Sequence1D, channel: int) -> Sequence1D:
    inputs = seq.inputs.copy()
    inputs[channel] = 0.0
    return replace(seq, inputs=inputs)


def localise(localiser: Localiser, seq: Sequence1D, *, reliance: bool = True) -> Localisation:
    """Classes, level estimates and (for fusion, when `reliance`) per-sample channel reliance of `seq`."""
    probs = probabilities(localiser.module, seq, localiser.variant)
    classes = np.asarray(probs.argmax(axis=0), dtype=np.int64)
    runs = predicted_levels(classes, seq.positions_mm)
    levels = {
        name: LevelEstimate(name, r.start_mm, r.end_mm, r.centre_mm, _confidence(probs, r), r.n_runs)
        for name, r in runs.items()
    }
    drops: dict[str, FloatArray] | None = None
    if reliance and localiser.variant == "fusion":
        idx = np.arange(probs.shape[1])
        chosen = probs[classes, idx]
        drops = {}
        for channel, name in enumerate(CHANNEL_NAMES):
            ablated = probabilities(localiser.module, _without_channel(seq, channel), "fusion")
            drops[name] = np.clip(chosen - ablated[classes, idx], 0.0, None)
    return Localisation(localiser.variant, probs, classes, levels, runs, drops)

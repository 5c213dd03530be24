"""Running a trained level localiser (MS-TCN) on a sequence: classes, per-level confidence, reliance.

Classes: the network's per-sample probabilities decoded under the anatomical order (`fusion.decode`:
each level at most once, L5 → L1, with the level and gap durations learned from the training labels and
stored in the sidecar); the raw per-sample argmax is kept beside them (`Localisation.raw_classes`).
Per-level confidence: the mean calibrated probability of the level's class over its decoded run (last
stage; calibrated: the logits divided by the temperature fitted on the validation sequences at training
time, `fusion.calibration`; T = 1 for a sidecar without one). A level whose confidence is below
`LocaliseConfig.abstain_below` is abstained: kept with its extent and confidence, flagged, not found.
Reliance (fusion only): each input channel is removed in turn (set to 0 and masked, exactly how a missing
signal enters the network) and the drop in the probability of the predicted class is measured per sample;
the channel whose removal costs more is the one the prediction relied on there. A drop below
`RELIANCE_MIN_DROP` for both channels is reported as 'either' (both alone would give the same answer).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np

from ..arrays import Float32Array, FloatArray, Int64Array
from ..checks import check_option
from ..config import Config
from ..errors import ConfigError
from ..levels.scheme import LEVEL_CLASSES, N_CLASSES, TRUSTED_FIRST, Method, PredictedLevel, predicted_levels
from ..models.checkpoint import LocaliserSidecar, load_state, sidecar_of
from ..models.mstcn_numpy import MSTCNConfig, NumpyMSTCN
from .calibration import softmax
from .decode import DecodeConfig, Durations, decode_levels
from .designs import DESIGNS, PAPER_DESIGN, DesignName
from .sequence import CHANNEL_NAMES, CHANNELS, Sequence1D, network_inputs

RELIANCE_MIN_DROP = 0.05
"""Probability drop [0, 1] below which removing a channel is taken as changing nothing."""


@dataclass(frozen=True)
class LocaliseConfig(Config):
    """How a localiser's probabilities become levels."""

    constrained: bool = True
    """Decode under the anatomical order (`fusion.decode`); False: the raw per-sample argmax."""
    decode: DecodeConfig = field(default_factory=DecodeConfig)
    calibrated: bool = True
    """Apply the temperature stored in the sidecar (T = 1 when it has none)."""
    abstain_below: float = 0.5
    """A level whose (calibrated) confidence is below this [0, 1] is abstained: reported, not found."""
    fusion_design: DesignName | None = None
    """How fusion combines its inputs (`fusion.designs`); None: the design the bundle records."""

    PRESETS: ClassVar[tuple[str, ...]] = ("default", "raw")

    def __post_init__(self) -> None:
        if not 0.0 <= self.abstain_below <= 1.0:
            raise ConfigError(f"abstain_below must lie in [0, 1], got {self.abstain_below}")
        if self.fusion_design is not None:
            check_option("fusion design", self.fusion_design, DESIGNS)

    @classmethod
    def preset(cls, name: str) -> LocaliseConfig:
        """`default`; `raw`: the paper's pipeline: its early fusion, the per-sample argmax, uncalibrated,
        never abstaining."""
        check_option("localisation preset", name, cls.PRESETS)
        if name == "raw":
            return cls(constrained=False, calibrated=False, abstain_below=0.0, fusion_design=PAPER_DESIGN)
        return cls()


class SequenceNetwork(Protocol):
    """What a localiser runs: x N×C×T and mask N×1×T (float32) → logits stages×N×classes×T (float32);
    `models.mstcn_numpy.NumpyMSTCN` for a loaded checkpoint."""

    def __call__(self, x: Float32Array, mask: Float32Array) -> Float32Array: ...


@dataclass(frozen=True, eq=False)
class Localiser:
    """A trained level localiser: the network (eval mode, numpy) and what travels with its weights."""

    network: SequenceNetwork
    variant: Method
    sidecar: LocaliserSidecar
    weights_sha256: str
    path: Path

    def describe(self) -> dict[str, Any]:
        """JSON-ready provenance for reports (no weights)."""
        side = self.sidecar
        return {
            "variant": self.variant,
            "path": str(self.path),
            "weights_sha256": self.weights_sha256,
            "network": dict(side.network),
            "epoch": side.epoch,
            "val_correct_levels": side.val_correct_levels,
            "trained_on_simulated": side.training.get("simulated"),
            "signals": None if side.signals is None else dict(side.signals),
            "temperature": self.temperature,
            "durations": self.durations.to_dict(),
        }

    def logits(self, seq: Sequence1D) -> FloatArray:
        """Class logits C×T of the network's last stage on `seq`."""
        x, mask = network_inputs(seq, self.variant)
        return np.asarray(self.network(x, mask)[-1, 0], dtype=np.float64)

    def probabilities(self, seq: Sequence1D, temperature: float = 1.0) -> FloatArray:
        """Class probabilities C×T of the last stage: softmax of the logits divided by `temperature`."""
        return softmax(self.logits(seq), temperature)

    @property
    def temperature(self) -> float:
        """Temperature fitted on the validation sequences (sidecar `calibration`), 1 when absent."""
        value = None if self.sidecar.calibration is None else self.sidecar.calibration.temperature
        return float(value) if value is not None and value > 0 else 1.0

    @property
    def durations(self) -> Durations:
        """Level and gap lengths learned from the training labels (sidecar `durations`), else the
        documented `fusion.decode.DEFAULT_DURATIONS`."""
        durations = self.sidecar.durations
        return Durations.from_dict(None if durations is None else dict(durations))

    @property
    def class_priors(self) -> FloatArray | None:
        """Class frequencies of the training labels (sidecar `class_priors`), None when absent."""
        value = self.sidecar.class_priors
        if value is None or len(value) != N_CLASSES:
            return None
        return np.asarray(value, dtype=np.float64)


def load_localiser(path: str | Path) -> Localiser:
    """Load a level-localiser checkpoint (.safetensors + sidecar written by `train.fusion`) to run in numpy
    (`models.mstcn_numpy`; no torch)."""
    state, doc = load_state(path, kind="level-localiser", framework="numpy")
    weights = Path(path).with_suffix(".safetensors")
    sidecar = LocaliserSidecar.from_dict(doc, sidecar_of(weights))
    variant = sidecar.variant
    if variant not in TRUSTED_FIRST:
        raise ConfigError(f"{weights}: unknown variant {variant!r} in its sidecar")
    try:
        config = MSTCNConfig(**sidecar.network)  # type: ignore[arg-type]
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{weights}: the sidecar's network description is unusable ({exc})") from exc
    if config.in_channels != len(CHANNELS[variant]) or config.n_classes != N_CLASSES:
        raise ConfigError(
            f"{weights}: network has {config.in_channels} inputs and {config.n_classes} classes; variant "
            f"{variant!r} needs {len(CHANNELS[variant])} and {N_CLASSES}"
        )
    try:
        network = NumpyMSTCN.from_state(config, state)
    except ConfigError as exc:
        raise ConfigError(f"{weights}: weights do not fit the network in its sidecar ({exc})") from exc
    return Localiser(network, variant, sidecar, sidecar.weights_sha256 or "", weights)


class LevelEstimate(NamedTuple):
    """One predicted level: extent and centre along the scan [mm], confidence [0, 1], runs found, and
    whether it is abstained (confidence below the threshold: reported, not counted as found)."""

    level: str
    start_mm: float
    end_mm: float
    centre_mm: float
    confidence: float
    n_runs: int
    abstained: bool = False


@dataclass(frozen=True, eq=False)
class Localisation:
    """What one variant predicts for one sequence."""

    variant: Method
    probabilities: FloatArray
    """Class probabilities C×T (last stage, calibrated when `temperature` ≠ 1)."""
    classes: Int64Array
    """Per-sample classes: decoded under the anatomical order (or the raw argmax when not constrained)."""
    levels: dict[str, LevelEstimate]
    runs: dict[str, PredictedLevel]
    reliance: dict[str, FloatArray] | None = None
    """Fusion only: per channel name, the per-sample drop in the predicted class's probability when that
    channel is removed."""
    raw_classes: Int64Array | None = None
    """Per-sample argmax of the probabilities (not decoded)."""
    raw_runs: dict[str, PredictedLevel] = field(default_factory=dict)
    """Each level's longest run in `raw_classes`."""
    temperature: float = 1.0
    """Temperature the logits were divided by."""
    constrained: bool = False
    """Whether `classes` were decoded under the anatomical order."""

    @property
    def found(self) -> dict[str, LevelEstimate]:
        """The levels not abstained."""
        return {k: v for k, v in self.levels.items() if not v.abstained}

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


def localise(
    localiser: Localiser, seq: Sequence1D, *, reliance: bool = True, config: LocaliseConfig | None = None
) -> Localisation:
    """Classes, level estimates and (for fusion, when `reliance`) per-sample channel reliance of `seq`."""
    config = config or LocaliseConfig()
    temperature = localiser.temperature if config.calibrated else 1.0
    probs = localiser.probabilities(seq, temperature)
    ablated: dict[str, FloatArray] | None = None
    if reliance and localiser.variant == "fusion":
        ablated = {
            name: localiser.probabilities(_without_channel(seq, channel), temperature)
            for channel, name in enumerate(CHANNEL_NAMES)
        }
    return localisation_of(
        localiser.variant,
        probs,
        seq,
        durations=localiser.durations,
        priors=localiser.class_priors,
        config=config,
        temperature=temperature,
        ablated=ablated,
    )


def localisation_of(
    variant: Method,
    probs: FloatArray,
    seq: Sequence1D,
    *,
    durations: Durations,
    priors: FloatArray | None,
    config: LocaliseConfig,
    temperature: float = 1.0,
    ablated: dict[str, FloatArray] | None = None,
) -> Localisation:
    """Classes and level estimates of the class probabilities `probs` (C×T) on `seq`'s grid, decoded as
    `config` says; `ablated`: per input name, the probabilities with that input removed (reliance)."""
    raw = np.asarray(probs.argmax(axis=0), dtype=np.int64)
    classes = raw
    if config.constrained:
        classes = decode_levels(
            probs, seq.positions_mm, durations=durations, priors=priors, valid=seq.valid, config=config.decode
        ).classes
    runs = predicted_levels(classes, seq.positions_mm)
    levels = {}
    for name, r in runs.items():
        confidence = _confidence(probs, r)
        levels[name] = LevelEstimate(
            name, r.start_mm, r.end_mm, r.centre_mm, confidence, r.n_runs, confidence < config.abstain_below
        )
    drops: dict[str, FloatArray] | None = None
    if ablated is not None:
        idx = np.arange(probs.shape[1])
        chosen = probs[classes, idx]
        drops = {name: np.clip(chosen - p[classes, idx], 0.0, None) for name, p in ablated.items()}
    raw_runs = runs if not config.constrained else predicted_levels(raw, seq.positions_mm)
    return Localisation(
        variant, probs, classes, levels, runs, drops, raw, raw_runs, temperature, config.constrained
    )

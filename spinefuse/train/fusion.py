"""Training the MS-TCN that locates the lumbar levels from signals along the spine.

One sequence per session: the force signal and the ultrasound signal on a common 1 mm grid (channels in
that order), the per-sample class from the labels (`evaluate.levels` scheme), and a mask of valid samples.
Variants use the same network and settings: 'fusion' (both channels), 'force' and 'us' (one channel each).
Recipe (the paper's): Adam lr 5e-4, batch 1, 110 epochs, the MS-TCN loss; the epoch is chosen on the
validation sequences only (most correctly classified levels, then lowest loss).

The sidecar also carries what decoding and calibration need at analysis time (`fusion.localiser`): the
level and gap durations and the class frequencies of the training labels (`fusion.decode`), and the
temperature of the chosen epoch's logits fitted on the validation sequences (`fusion.calibration`;
the validation sequences are the held-out sessions of training; the test sessions stay untouched).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config
from ..errors import ConfigError
from ..evaluate.levels import score_levels
from ..fusion.calibration import fit_temperature
from ..fusion.decode import class_priors, learn_durations
from ..fusion.sequence import CHANNELS, Sequence1D, logits, make_sequence, predict, tensors
from ..levels.scheme import N_CLASSES, TRUSTED_FIRST, Method
from ..models.checkpoint import save_checkpoint
from ..models.mstcn import MSTCN, MSTCNConfig, mstcn_loss
from ..progress import CountProgress
from ..signals.settings import SignalSettings

__all__ = [
    "CHANNELS",
    "TRUSTED_FIRST",
    "FusionRun",
    "FusionTrainConfig",
    "Method",
    "Sequence1D",
    "make_sequence",
    "predict",
    "session_sequence",
    "train_fusion",
]


@dataclass(frozen=True)
class FusionTrainConfig(Config):
    """Settings shared by the three variants (the paper's values by default)."""

    variant: Method = "fusion"
    epochs: int = 110
    lr: float = 5e-4
    seed: int = 0
    network: MSTCNConfig = field(default_factory=MSTCNConfig)
    modality_dropout: float = 0.0
    """Fusion only: probability [0, 1] that a training sequence, each epoch, loses one input (zeros, as a
    missing signal enters) or has it corrupted (`corrupt_input`); 0: the paper's training."""


@dataclass
class FusionRun:
    config: FusionTrainConfig
    best_epoch: int = 0
    best_correct: int = -1
    best_loss: float = float("inf")
    history: list[dict[str, float]] = field(default_factory=list)
    checkpoint: Path | None = None
    temperature: float = 1.0
    """Fitted on the validation sequences for the chosen epoch."""


def train_fusion(
    train: Sequence[Sequence1D],
    val: Sequence[Sequence1D],
    config: FusionTrainConfig,
    out_path: Path,
    progress: CountProgress | None = None,
    *,
    signals: SignalSettings | None = None,
    simulated: bool | None = None,
    init: Path | None = None,
) -> FusionRun:
    """Train one variant; save the best validation epoch as `out_path` (.safetensors + sidecar).

    `signals` (the settings the sequences were made with) and `simulated` (whether they come from simulated
    sessions) are recorded in the sidecar, so that analysis can make its signals the same way. `init`: a
    level-localiser checkpoint of the same variant and network to start from instead of a random
    initialisation (recorded in the sidecar's `training.init`)."""
    import torch

    if not train or not val:
        raise ConfigError("fusion training needs at least one training and one validation sequence")
    unlabelled = [s.session_id for s in (*train, *val) if s.labels is None]
    if unlabelled:
        raise ConfigError(f"fusion training needs labelled sequences; unlabelled: {', '.join(unlabelled)}")
    torch.manual_seed(config.seed)
    network = MSTCNConfig(
        **(config.network.to_dict() | {"in_channels": len(CHANNELS[config.variant]), "n_classes": N_CLASSES})
    )
    model = MSTCN(network)
    started_from = None if init is None else load_initial_localiser(model, init, config.variant, network)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    run = FusionRun(config)
    labels = [s.labels for s in train if s.labels is not None]
    fixed = {
        "kind": "level-localiser",
        "architecture": "mstcn",
        "network": network.to_dict(),
        "variant": config.variant,
        "inputs": ["force", "us"] if config.variant == "fusion" else [config.variant],
        "class_scheme": "evaluate.levels (0 background, 1-5 L5..L1, 6 gap)",
        "signals": signals.to_dict() if signals else None,
        "durations": learn_durations(labels).to_dict(),
        "class_priors": class_priors(s.classes for s in train).tolist(),
        "training": {
            "simulated": simulated,
            "config": config.to_dict(),
            "train": [s.session_id for s in train],
            "val": [s.session_id for s in val],
        }
        | ({} if started_from is None else {"init": started_from}),
    }
    best_state: dict[str, Any] = {}
    order_rng = np.random.default_rng(config.seed)
    for epoch in range(1, config.epochs + 1):
        model.train()
        total = 0.0
        for i in order_rng.permutation(len(train)):
            seq = train[int(i)]
            drop = config.variant == "fusion" and config.modality_dropout > 0
            if drop and order_rng.random() < config.modality_dropout:
                seq = corrupt_input(seq, order_rng)
            x, y, mask = tensors(seq, config.variant)
            optimiser.zero_grad()
            loss = mstcn_loss(model(x, mask), y, mask)
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            total += float(loss.detach())
        correct, val_loss = 0, 0.0
        for seq in val:
            x, y, mask = tensors(seq, config.variant)
            model.eval()
            with torch.inference_mode():
                val_loss += float(mstcn_loss(model(x, mask), y, mask))
            assert seq.labels is not None
            scores = score_levels(predict(model, seq, config.variant), seq.positions_mm, seq.labels)
            correct += sum(s.correct for s in scores)
        run.history.append(
            {
                "epoch": epoch,
                "loss": total / len(train),
                "val_loss": val_loss / len(val),
                "val_correct": correct,
            }
        )
        if (correct, -val_loss) > (run.best_correct, -run.best_loss):
            run.best_epoch, run.best_correct, run.best_loss = epoch, correct, val_loss
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            metrics = {"val_correct_levels": correct, "val_loss": val_loss / len(val), "epoch": epoch}
            run.checkpoint = save_checkpoint(out_path, model, fixed | {"metrics": metrics})
        if progress:
            progress(epoch, config.epochs)
    model.load_state_dict(best_state)
    calibration = calibrate(model, val, config.variant)
    run.temperature = float(calibration["temperature"])
    metrics = {
        "val_correct_levels": run.best_correct,
        "val_loss": run.best_loss / len(val),
        "epoch": run.best_epoch,
    }
    run.checkpoint = save_checkpoint(
        out_path, model, fixed | {"metrics": metrics, "calibration": calibration}
    )
    return run


def load_initial_localiser(model: Any, init: Path, variant: Method, network: MSTCNConfig) -> dict[str, str]:
    """Load the level-localiser checkpoint `init` into `model` (an MS-TCN of `network` for `variant`);
    returns its path and weights' SHA-256. `ConfigError` naming the file when it is another variant's or
    another network's."""
    from ..models.checkpoint import load_state

    state, doc = load_state(init, kind="level-localiser")
    inputs = ["force", "us"] if variant == "fusion" else [variant]
    if list(doc.get("inputs") or []) != inputs:
        raise ConfigError(
            f"{init}: a localiser of {doc.get('inputs')} cannot initialise the {variant} localiser ({inputs})"
        )
    if dict(doc.get("network") or {}) != network.to_dict():
        raise ConfigError(
            f"{init}: its network {doc.get('network')} differs from the one trained ({network.to_dict()})"
        )
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise ConfigError(f"{init}: weights do not fit the MS-TCN: {str(exc).splitlines()[0]}") from None
    return {"path": str(init), "weights_sha256": str(doc.get("weights_sha256"))}


def localiser_network(init: Path) -> MSTCNConfig:
    """The MS-TCN settings of the level-localiser checkpoint `init` (to fine-tune it with the same)."""
    from ..models.checkpoint import read_sidecar

    doc = read_sidecar(init, kind="level-localiser")
    return MSTCNConfig(**dict(doc["network"]))


def corrupt_input(seq: Sequence1D, rng: np.random.Generator) -> Sequence1D:
    """`seq` with one input (chosen at random) removed (zeros, half the time), shifted circularly by a
    random 30–70 % of its valid length (a signal in the wrong place), or with a random 20–50 % stretch
    replaced by its mean (a stretch without pattern); what modality dropout trains on."""
    inputs = seq.inputs.copy()
    channel = int(rng.integers(2))
    idx = np.flatnonzero(seq.valid)
    how = rng.random()
    if how < 0.5 or idx.size < 4:
        inputs[channel] = 0.0
    elif how < 0.75:
        values = inputs[channel]
        values[idx] = np.roll(values[idx], int(idx.size * rng.uniform(0.3, 0.7)))
    else:
        length = int(idx.size * rng.uniform(0.2, 0.5))
        start = int(rng.integers(0, idx.size - length + 1))
        inputs[channel, idx[start : start + length]] = float(np.mean(inputs[channel, idx]))
    return replace(seq, inputs=inputs)


def calibrate(model: Any, val: Sequence[Sequence1D], variant: Method) -> dict[str, Any]:
    """Temperature scaling of the last stage's logits on the labelled valid samples of `val`, with the mean
    negative log-likelihood before (T = 1) and after."""
    from ..fusion.calibration import softmax

    z = np.concatenate([logits(model, s, variant)[:, s.valid & (s.classes >= 0)] for s in val], axis=1)
    y = np.concatenate([s.classes[s.valid & (s.classes >= 0)] for s in val])
    temperature = fit_temperature(z, y)

    def nll(t: float) -> float:
        p = softmax(z, t)[y, np.arange(y.size)]
        return float(-np.mean(np.log(np.clip(p, 1e-12, None)))) if y.size else float("nan")

    return {
        "method": "temperature scaling (Guo et al. 2017) of the last stage's logits",
        "temperature": temperature,
        "fitted_on": [s.session_id for s in val],
        "n_samples": int(y.size),
        "val_nll_before": nll(1.0),
        "val_nll_after": nll(temperature),
    }


def session_sequence(
    session: Any,
    frame_model: Any | None,
    *,
    session_id: str,
    subject_id: str,
    settings: SignalSettings | None = None,
) -> Sequence1D:
    """The two signals of a labelled session on its grid: force from the wrench; ultrasound from the frames
    scored by `frame_model` (or the recorded probability stream when `frame_model` is None)."""
    from ..signals.session import session_signals

    if session.labels is None:
        raise ConfigError(f"{session.source}: fusion training needs level labels")
    signals = session_signals(session, frame_model, settings)
    if signals.force is None or signals.us is None:
        raise ConfigError(f"{session.source}: fusion training needs both signals ({signals.missing})")
    return make_sequence(
        session_id,
        subject_id,
        signals.grid.positions_mm,
        signals.force.values,
        signals.us.values,
        signals.force.valid & signals.us.valid,
        session.labels,
    )

"""Inputs of the level localiser: one session's two signals on its spatial grid, with classes and mask.

Channels are (force, ultrasound), in that order; a variant reads the channels it names (`CHANNELS`).
Invalid samples are 0 in the inputs and masked out of the network and the loss.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..arrays import BoolArray, Float32Array, FloatArray, Int64Array
from ..io import Labels
from ..levels.scheme import Method, labels_to_classes

if TYPE_CHECKING:
    from ..signals.session import SessionSignals

CHANNELS: dict[Method, tuple[int, ...]] = {"fusion": (0, 1), "force": (0,), "us": (1,)}
CHANNEL_NAMES: tuple[str, str] = ("force", "us")
IGNORE = -100
"""Class of samples without a label (ignored by the loss)."""


@dataclass(frozen=True)
class Sequence1D:
    """Signals of one session on its grid: inputs 2×T (force, US), classes T (`IGNORE` where unlabelled)."""

    session_id: str
    subject_id: str
    positions_mm: FloatArray
    inputs: Float32Array
    classes: Int64Array
    valid: BoolArray
    labels: Labels | None


def make_sequence(
    session_id: str,
    subject_id: str,
    positions_mm: FloatArray,
    force: FloatArray,
    us: FloatArray,
    valid: BoolArray,
    labels: Labels | None,
) -> Sequence1D:
    """Stack the two signals (NaN → 0 and masked) and derive the per-sample classes from the labels."""
    inputs = np.nan_to_num(np.vstack([force, us]).astype(np.float32))
    if labels is None:
        classes = np.full(len(positions_mm), IGNORE, dtype=np.int64)
    else:
        classes = labels_to_classes(labels, positions_mm).astype(np.int64)
    classes = np.where(valid, classes, IGNORE)
    return Sequence1D(session_id, subject_id, positions_mm, inputs, classes, valid, labels)


def network_inputs(seq: Sequence1D, variant: Method) -> tuple[Float32Array, Float32Array]:
    """(x 1×C×T, mask 1×1×T) float32 arrays of `seq` for `variant`: what the network reads."""
    x = np.ascontiguousarray(seq.inputs[list(CHANNELS[variant])], dtype=np.float32)[None]
    return x, seq.valid.astype(np.float32)[None, None]


def tensors(seq: Sequence1D, variant: Method) -> tuple[Any, Any, Any]:
    """(x 1×C×T, classes 1×T, mask 1×1×T) torch tensors of `seq` for `variant` (training)."""
    import torch

    x, mask = network_inputs(seq, variant)
    return torch.from_numpy(x), torch.from_numpy(seq.classes)[None], torch.from_numpy(mask)


def logits(model: Any, seq: Sequence1D, variant: Method) -> FloatArray:
    """Class logits C×T of the last stage of the torch network `model` (training and validation), in eval
    mode without gradients. A loaded localiser runs in numpy: `fusion.localiser.Localiser.logits`."""
    import torch

    model.eval()
    x, _, mask = tensors(seq, variant)
    with torch.inference_mode():
        out = model(x, mask)[-1, 0].numpy()
    return np.asarray(out, dtype=np.float64)


def probabilities(model: Any, seq: Sequence1D, variant: Method, temperature: float = 1.0) -> FloatArray:
    """Class probabilities C×T of the last stage of the torch network `model`: softmax of the logits
    divided by `temperature`."""
    from .calibration import softmax

    return softmax(logits(model, seq, variant), temperature)


def predict(model: Any, seq: Sequence1D, variant: Method) -> Int64Array:
    """Per-sample classes from the last stage of the torch network `model`."""
    return np.asarray(probabilities(model, seq, variant).argmax(axis=0), dtype=np.int64)


def signals_sequence(
    signals: SessionSignals,
    variant: Method,
    session_id: str = "",
    labels: Labels | None = None,
    removed: frozenset[str] = frozenset(),
) -> Sequence1D | str:
    """The input sequence of `variant` from a session's signals (`analyze`, `replay`), or the reason it
    cannot be made. Channels named in `removed` enter as a missing signal does: zeros, their validity
    ignored."""
    needs = [("force", signals.force), ("us", signals.us)]
    missing = [
        signals.missing.get(name, f"no {name} signal")
        for k, (name, sig) in enumerate(needs)
        if k in CHANNELS[variant] and sig is None
    ]
    if missing:
        return "; ".join(missing)
    n = signals.grid.n
    force = signals.force if "force" not in removed else None
    us = signals.us if "us" not in removed else None
    valid = np.ones(n, dtype=bool)
    if 0 in CHANNELS[variant] and force is not None:
        valid &= force.valid
    if 1 in CHANNELS[variant] and us is not None:
        valid &= us.valid
    if not np.any(valid):
        return "no grid sample has valid inputs"
    return make_sequence(
        session_id,
        "",
        signals.grid.positions_mm,
        force.values if force is not None else np.zeros(n),
        us.values if us is not None else np.zeros(n),
        valid,
        labels,
    )

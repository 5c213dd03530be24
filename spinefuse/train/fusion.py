"""Training the MS-TCN that locates the lumbar levels from signals along the spine.

One sequence per session: the force signal and the ultrasound signal on a common 1 mm grid (channels in
that order), the per-sample class from the labels (`evaluate.levels` scheme), and a mask of valid samples.
Variants use the same network and settings: 'fusion' (both channels), 'force' and 'us' (one channel each).
Recipe (DESIGN.md §2): Adam lr 5e-4, batch 1, 110 epochs, the MS-TCN loss; the epoch is chosen on the
validation sequences only (most correctly classified levels, then lowest loss).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError
from ..evaluate.levels import N_CLASSES, labels_to_classes, score_levels
from ..io import Labels
from ..models.checkpoint import save_checkpoint
from ..models.mstcn import MSTCN, MSTCNConfig, mstcn_loss

Variant = Literal["fusion", "force", "us"]
VARIANTS: tuple[Variant, ...] = ("fusion", "force", "us")
CHANNELS: dict[Variant, tuple[int, ...]] = {"fusion": (0, 1), "force": (0,), "us": (1,)}


@dataclass(frozen=True)
class Sequence1D:
    """Signals of one session on its grid: inputs 2×T (force, US), classes T (-100 where unlabelled)."""

    session_id: str
    subject_id: str
    positions_mm: npt.NDArray[np.float64]
    inputs: npt.NDArray[np.float32]
    classes: npt.NDArray[np.int64]
    valid: npt.NDArray[np.bool_]
    labels: Labels


def make_sequence(
    session_id: str,
    subject_id: str,
    positions_mm: npt.NDArray[np.float64],
    force: npt.NDArray[np.float64],
    us: npt.NDArray[np.float64],
    valid: npt.NDArray[np.bool_],
    labels: Labels,
) -> Sequence1D:
    """Stack the two signals (NaN → 0 and masked) and derive the per-sample classes from the labels."""
    inputs = np.nan_to_num(np.vstack([force, us]).astype(np.float32))
    classes = labels_to_classes(labels, positions_mm).astype(np.int64)
    classes = np.where(valid, classes, -100)
    return Sequence1D(session_id, subject_id, positions_mm, inputs, classes, valid, labels)


@dataclass(frozen=True)
class FusionTrainConfig:
    """Settings shared by the three variants (the paper's values by default)."""

    variant: Variant = "fusion"
    epochs: int = 110
    lr: float = 5e-4
    seed: int = 0
    network: MSTCNConfig = field(default_factory=MSTCNConfig)


@dataclass
class FusionRun:
    config: FusionTrainConfig
    best_epoch: int = 0
    best_correct: int = -1
    best_loss: float = float("inf")
    history: list[dict[str, float]] = field(default_factory=list)
    checkpoint: Path | None = None


def _tensors(seq: Sequence1D, variant: Variant) -> tuple[Any, Any, Any]:
    import torch

    x = torch.from_numpy(seq.inputs[list(CHANNELS[variant])])[None]
    y = torch.from_numpy(seq.classes)[None]
    mask = torch.from_numpy(seq.valid.astype(np.float32))[None, None]
    return x, y, mask


def predict(model: Any, seq: Sequence1D, variant: Variant) -> npt.NDArray[np.int64]:
    """Per-sample classes from the last stage."""
    import torch

    model.eval()
    x, _, mask = _tensors(seq, variant)
    with torch.inference_mode():
        out = model(x, mask)[-1, 0].argmax(dim=0).numpy()
    return np.asarray(out, dtype=np.int64)


def train_fusion(
    train: Sequence[Sequence1D],
    val: Sequence[Sequence1D],
    config: FusionTrainConfig,
    out_path: Path,
    progress: Callable[[int, int], None] | None = None,
) -> FusionRun:
    """Train one variant; save the best validation epoch as `out_path` (.safetensors + sidecar)."""
    import torch

    if not train or not val:
        raise ConfigError("fusion training needs at least one training and one validation sequence")
    torch.manual_seed(config.seed)
    network = MSTCNConfig(
        **(asdict(config.network) | {"in_channels": len(CHANNELS[config.variant]), "n_classes": N_CLASSES})
    )
    model = MSTCN(network)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    run = FusionRun(config)
    order_rng = np.random.default_rng(config.seed)
    for epoch in range(1, config.epochs + 1):
        model.train()
        total = 0.0
        for i in order_rng.permutation(len(train)):
            x, y, mask = _tensors(train[int(i)], config.variant)
            optimiser.zero_grad()
            loss = mstcn_loss(model(x, mask), y, mask)
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            total += float(loss.detach())
        correct, val_loss = 0, 0.0
        for seq in val:
            x, y, mask = _tensors(seq, config.variant)
            model.eval()
            with torch.inference_mode():
                val_loss += float(mstcn_loss(model(x, mask), y, mask))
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
            run.checkpoint = save_checkpoint(
                out_path,
                model,
                {
                    "kind": "level-localiser",
                    "architecture": "mstcn",
                    "network": network.to_dict(),
                    "variant": config.variant,
                    "inputs": ["force", "us"] if config.variant == "fusion" else [config.variant],
                    "class_scheme": "evaluate.levels (0 background, 1-5 L5..L1, 6 gap)",
                    "training": {
                        "config": asdict(config),
                        "train": [s.session_id for s in train],
                        "val": [s.session_id for s in val],
                    },
                    "metrics": {
                        "val_correct_levels": correct,
                        "val_loss": val_loss / len(val),
                        "epoch": epoch,
                    },
                },
            )
        if progress:
            progress(epoch, config.epochs)
    return run


def session_sequence(
    session: Any,
    frame_model: Any | None,
    *,
    session_id: str,
    subject_id: str,
    force_config: Any | None = None,
    us_config: Any | None = None,
    step_mm: float = 1.0,
) -> Sequence1D:
    """The two signals of a labelled session on its 1 mm grid: force from the wrench; ultrasound from the
    frames scored by `frame_model` (or the recorded probability stream when `frame_model` is None)."""
    from ..models.scoring import score_frames
    from ..signals.force import force_signal
    from ..signals.grid import fit_spine_axis, make_grid, position_along_mm
    from ..signals.ultrasound import session_ultrasound_signal

    if session.labels is None:
        raise ConfigError(f"{session.source}: fusion training needs level labels")
    axis = fit_spine_axis(session.pose)
    grid = make_grid(position_along_mm(axis, session.pose, session.pose.t_ns), step_mm=step_mm)
    force = force_signal(session, grid, force_config, axis)
    scores = score_frames(frame_model, session.frames) if frame_model is not None else None
    us = session_ultrasound_signal(session, scores, grid, us_config, axis)
    return make_sequence(
        session_id,
        subject_id,
        grid.positions_mm,
        force.values,
        us.values,
        force.valid & us.valid,
        session.labels,
    )

"""Fine-tuning on force pseudo-labels (`train.adapt`, steps 3 and 4): the frame CNN from the source bundle's
weights on the pseudo-labelled frames (class-balanced), then the US-only localiser on the US signals the
adapted CNN makes, the force levels as its labels."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ConfigError
from ...fusion.bundle import ModelBundle
from ...fusion.sequence import Sequence1D, make_sequence
from ...io import open_session
from ...models.frame_region import session_frame_region
from ...models.frames import Preprocessing
from ...progress import StageProgress
from ..augment import FrameAugmentation
from ..bundle import stage_progress
from ..cnn import CNNTrainConfig, evaluate_checkpoint, train_model
from ..data import FrameSet, balanced, frame_classes, resize_frames
from ..fusion import FusionTrainConfig, localiser_network, train_fusion
from .config import AdaptConfig
from .pseudo_labels import PseudoLabelled


def pseudo_frames(rec: PseudoLabelled, input_size: tuple[int, int], margin_mm: float) -> FrameSet:
    """The pseudo-labelled frames of one recording, prepared as `analyze` prepares them before scoring
    (`models.frame_region`) and resized to `input_size` (height, width) [px] as training resizes them."""
    session = open_session(rec.path)
    if session.frames is None:
        raise ConfigError(f"{rec.path}: no ultrasound frames to adapt the frame CNN on")
    classes = frame_classes(session, rec.labels(), margin_mm)
    wanted = np.flatnonzero(classes >= 0)
    region = session_frame_region(session)
    frames = region.prepared_stream(session.frames) if region is not None else session.frames
    images = [np.asarray(f.image) for f in frames.iter_indices(wanted.tolist())]
    return FrameSet(
        resize_frames(images, input_size),
        classes[wanted],
        np.array([rec.subject_id] * len(wanted)),
        rec.simulated,
    )


def pooled_frames(recs: Sequence[PseudoLabelled], cnn: CNNTrainConfig, config: AdaptConfig) -> FrameSet:
    parts = [pseudo_frames(r, cnn.input_size, config.margin_mm) for r in recs]
    pooled = FrameSet(
        np.concatenate([p.images for p in parts]),
        np.concatenate([p.classes for p in parts]),
        np.concatenate([p.subjects for p in parts]),
        all(p.simulated for p in parts),
    )
    counts = pooled.counts()
    if min(counts.values()) == 0:
        names = ", ".join(r.session_id for r in recs)
        raise ConfigError(f"the pseudo-labelled frames of {names} hold no frames of one class ({counts})")
    return balanced(pooled, config.seed, config.max_frames_per_class)


def fine_tune_config(source: ModelBundle, config: AdaptConfig) -> CNNTrainConfig:
    """The fine-tuning recipe of the source bundle's frame CNN: its architecture and input size, every
    layer trained (`mode='random'` builds it; the weights then come from the bundle), its preprocessing, and
    augmentation where it was trained with it."""
    assert source.frame_model is not None
    from ...models.checkpoint import read_sidecar

    assert source.info.frame_cnn is not None
    side = read_sidecar(source.root / source.info.frame_cnn)
    size = side["preprocessing"]["input_size"]
    recorded = side.get("training", {}).get("config", {}).get("augment")
    return CNNTrainConfig(
        architecture=str(side["architecture"]),
        mode="random",
        epochs=config.epochs,
        lr=config.lr,
        lr_step_epochs=max(config.epochs, 1),
        batch_size=config.batch_size,
        input_size=(int(size[0]), int(size[1])),
        max_frames_per_class=config.max_frames_per_class,
        seed=config.seed,
        threads=config.threads,
        augment=FrameAugmentation.from_dict(recorded) if recorded else None,
        standardise=Preprocessing.from_dict(side["preprocessing"]).standardise,
    )


def fine_tune_cnn(
    source_cnn: Path,
    adapt: Sequence[PseudoLabelled],
    val: Sequence[PseudoLabelled],
    cnn: CNNTrainConfig,
    config: AdaptConfig,
    run_dir: Path,
    cnn_path: Path,
    report: StageProgress,
) -> dict[str, Any]:
    """Fine-tune the frame CNN `source_cnn` on the adaptation frames in `run_dir` (`train.adapt`, step 3),
    copy the chosen checkpoint to `cnn_path` and return the stage's record: its history and its agreement
    with the validation frames' pseudo-labels, beside the source CNN's."""
    train_frames, val_frames = pooled_frames(adapt, cnn, config), pooled_frames(val, cnn, config)
    run = train_model(
        train_frames,
        val_frames,
        cnn,
        run_dir,
        progress=stage_progress(report, "fine-tuning the frame CNN"),
        label="adapted frame CNN",
        init=source_cnn,
    )
    assert run.checkpoint is not None
    shutil.copy(run.checkpoint, cnn_path)
    shutil.copy(run.checkpoint.with_suffix(".json"), cnn_path.with_suffix(".json"))
    before = evaluate_checkpoint(source_cnn, val_frames)
    return {
        "config": cnn.to_dict(),
        "started_from": str(source_cnn),
        "best_epoch": run.best_epoch,
        "history": run.history,
        "adapt_frames": train_frames.counts(),
        "val_frames": val_frames.counts(),
        "val_agreement": run.val_accuracy,
        "source_val_agreement": before["accuracy"],
    }


def us_sequences(
    recs: Sequence[PseudoLabelled], bundle: ModelBundle, report: StageProgress, stage: str
) -> list[Sequence1D]:
    """The US signals `bundle`'s frame CNN makes of `recs`, with the force levels as their labels."""
    from ...signals.session import session_signals

    out: list[Sequence1D] = []
    for done, rec in enumerate(recs, start=1):
        session = open_session(rec.path)
        signals = session_signals(session, bundle.frame_model, bundle.settings)
        if signals.us is not None:
            valid = signals.us.valid & (signals.force.valid if signals.force is not None else True)
            force = signals.force.values if signals.force is not None else np.zeros(signals.grid.n)
            out.append(
                make_sequence(
                    rec.session_id,
                    rec.subject_id,
                    signals.grid.positions_mm,
                    force,
                    signals.us.values,
                    np.asarray(valid, dtype=bool),
                    rec.labels(),
                )
            )
        report(stage, done, len(recs))
    return out


def fine_tune_us(
    source: ModelBundle,
    adapted: ModelBundle,
    adapt: Sequence[PseudoLabelled],
    val: Sequence[PseudoLabelled],
    config: AdaptConfig,
    us_path: Path,
    report: StageProgress,
) -> dict[str, Any]:
    """Fine-tune the source's US-only localiser on the adapted CNN's signals (`train.adapt`, step 4)."""
    start = source.localisers["us"].path.with_suffix(".safetensors")
    train_seqs = us_sequences(adapt, adapted, report, "US signals of the adaptation recordings")
    val_seqs = us_sequences(val, adapted, report, "US signals of the validation recordings")
    if not train_seqs or not val_seqs:
        return {"trained": False, "why": "a part has no recording with a US signal"}
    simulated = all(r.simulated for r in (*adapt, *val)) and source.trained_on_simulated is True
    run = train_fusion(
        train_seqs,
        val_seqs,
        FusionTrainConfig(
            variant="us",
            epochs=config.localiser_epochs,
            lr=config.localiser_lr,
            seed=config.seed,
            network=localiser_network(start),
        ),
        us_path,
        progress=stage_progress(report, "fine-tuning the US-only localiser"),
        signals=source.settings,
        simulated=simulated,
        init=start,
    )
    return {
        "trained": True,
        "started_from": str(start),
        "epochs": config.localiser_epochs,
        "best_epoch": run.best_epoch,
        "val_levels_agreeing": run.best_correct,
        "temperature": run.temperature,
        "labels": "force pseudo-labels",
    }

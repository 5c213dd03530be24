"""Training the vertebra/gap frame CNN the paper's way, with subject-level cross-validation.

Recipe (the paper's): Adam, cross-entropy, lr 5e-4 decayed ×0.1 every 5 epochs, 30 epochs, class-balanced
frames; ResNet18, DenseNet121 and VGG11-bn, each trained in three modes (ImageNet init + fine-tune all;
ImageNet init + last layer only; random init). Epochs are selected on the validation subjects only.
Every run saves a checkpoint (safetensors + JSON sidecar) after each epoch and resumes from it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..arrays import Int64Array
from ..checks import check_option
from ..config import Config
from ..errors import ConfigError, DocumentError
from ..log import logger
from ..models.checkpoint import (
    TrainingStateSidecar,
    file_sha256,
    load_state,
    read_sidecar,
    save_checkpoint,
    save_tensors,
    sidecar_of,
)
from ..models.frames import CLASSES, Preprocessing, TrainingMode, architecture, build_frame_model
from ..progress import StageProgress
from .augment import FrameAugmentation, augment_frames
from .data import FrameSet


@dataclass(frozen=True)
class CNNTrainConfig(Config):
    """Every tunable of a frame-CNN training run; the defaults are the paper's."""

    architecture: str = "resnet18"
    mode: TrainingMode = "finetune"
    epochs: int = 30
    lr: float = 5e-4
    lr_step_epochs: int = 5
    lr_gamma: float = 0.1
    batch_size: int = 32
    input_size: tuple[int, int] = (224, 224)
    max_frames_per_class: int | None = None
    seed: int = 0
    threads: int | None = None
    imagenet: str | None = None
    """ImageNet weights: a local state-dict file, or 'download' (torchvision's download, needs a network)."""
    augment: FrameAugmentation | None = None
    """Each training frame redrawn per batch (`train.augment`); None: as recorded (the paper's recipe)."""
    standardise: bool = False
    """Frames standardised one by one instead of normalised with the ImageNet statistics
    (`Preprocessing.standardise`, recorded with the weights)."""

    def preprocessing(self) -> Preprocessing:
        """How this run's frames become network input (what its checkpoints record)."""
        return Preprocessing(input_size=self.input_size, standardise=self.standardise)

    PRESETS: ClassVar[tuple[str, ...]] = ("paper", "quick")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> CNNTrainConfig:
        """`paper`: the defaults (the paper's recipe); `quick`: minutes on a 2-core CPU (3 epochs, 64×64
        input, ≤ 150 frames a class). `overrides` replace fields on top."""
        if check_option("CNN training preset", name, cls.PRESETS) == "quick":
            base = cls(
                epochs=3, lr_step_epochs=2, input_size=(64, 64), max_frames_per_class=150, batch_size=32
            )
        else:
            base = cls()
        return replace(base, **overrides)

    def key(self) -> str:
        """A short hash of the settings that shape the weights (resuming requires the same key)."""
        doc = self.to_dict() | {"threads": None}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:12]


@dataclass
class RunResult:
    """One trained model: its best validation epoch, accuracies and checkpoint."""

    config: CNNTrainConfig
    best_epoch: int
    val_accuracy: float
    history: list[dict[str, float]] = field(default_factory=list)
    checkpoint: Path | None = None
    resumed_from: int = 0


def _torch_setup(config: CNNTrainConfig) -> Any:
    import torch

    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    return torch


def _tensors(frames: FrameSet, preprocessing: Preprocessing, *, normalised: bool = True) -> tuple[Any, Any]:
    """The frames as network input N×C×H×W (or, not `normalised`, resized N×1×H×W in [0, 1]) and classes."""
    import torch

    images = [img for img in frames.images]
    x = preprocessing.batch(images) if normalised else preprocessing.resized(images)
    return x, torch.from_numpy(frames.classes.astype(np.int64))


def accuracy(model: Any, x: Any, y: Any, batch_size: int = 128) -> tuple[float, Int64Array]:
    """Frame accuracy and predictions of `model` on tensors x, y."""
    import torch

    model.eval()
    preds = []
    with torch.inference_mode():
        for start in range(0, len(x), batch_size):
            preds.append(model(x[start : start + batch_size]).argmax(dim=1))
    pred = torch.cat(preds).numpy() if preds else np.empty(0, dtype=np.int64)
    return (float(np.mean(pred == y.numpy())) if len(pred) else float("nan")), pred.astype(np.int64)


def train_model(
    train: FrameSet,
    val: FrameSet,
    config: CNNTrainConfig,
    run_dir: Path,
    *,
    progress: StageProgress | None = None,
    label: str = "",
    init: Path | None = None,
) -> RunResult:
    """Train one model, keep the epoch with the best validation accuracy, resume an interrupted run.

    `run_dir` holds `last.safetensors` (with the optimiser state, for resuming) and `best.safetensors`.
    `init`: a frame-classifier checkpoint of the same architecture and input size to start from instead
    of `config.mode`'s initialisation (fine-tuning a bundle's frame CNN); a run started from other
    weights is not resumed.
    """
    if config.epochs < 1:
        raise ConfigError(f"training needs at least 1 epoch, not {config.epochs}")
    for name, part in (("training", train), ("validation", val)):
        if len(part) == 0 or min(part.counts().values()) == 0:
            raise ConfigError(
                f"{label or run_dir}: the {name} subjects have no frames of one class "
                f"({part.counts()}); check the splits and labels"
            )
    torch = _torch_setup(config)
    preprocessing = config.preprocessing()
    data_key = (
        ",".join(sorted(set(train.subjects.tolist()))) + "|" + ",".join(sorted(set(val.subjects.tolist())))
    )
    model = build_frame_model(config.architecture, mode=config.mode, imagenet=config.imagenet)
    started_from: dict[str, str] | None = None
    if init is not None:
        started_from = {"path": str(init), "weights_sha256": load_initial_weights(model, init, config)}
        data_key += "|init:" + started_from["weights_sha256"]
    params = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.Adam(params, lr=config.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(
        optimiser, step_size=config.lr_step_epochs, gamma=config.lr_gamma
    )
    x_train, y_train = _tensors(train, preprocessing, normalised=False)
    x_val, y_val = _tensors(val, preprocessing)
    result = RunResult(config, best_epoch=0, val_accuracy=-1.0)
    start_epoch = _resume(run_dir, config, data_key, model, optimiser, scheduler, result)
    loss_fn = torch.nn.CrossEntropyLoss()
    generator = torch.Generator().manual_seed(config.seed)
    for _ in range(
        start_epoch
    ):  # the shuffles of the epochs already run, so a resumed run continues the same
        torch.randperm(len(x_train), generator=generator)
    for epoch in range(start_epoch, config.epochs):
        model.train()
        order = torch.randperm(len(x_train), generator=generator)
        augment_rng = torch.Generator().manual_seed(config.seed + 7919 * (epoch + 1))  # resumable per epoch
        total = 0.0
        for start in range(0, len(order), config.batch_size):
            idx = order[start : start + config.batch_size]
            x = x_train[idx]
            if config.augment is not None:
                x = augment_frames(x, config.augment, augment_rng)
            optimiser.zero_grad()
            loss = loss_fn(model(preprocessing.normalise(x)), y_train[idx])
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(idx)
        scheduler.step()
        val_acc, _ = accuracy(model, x_val, y_val)
        result.history.append(
            {"epoch": epoch + 1, "loss": total / max(1, len(order)), "val_accuracy": val_acc}
        )
        if val_acc > result.val_accuracy:
            result.val_accuracy, result.best_epoch = val_acc, epoch + 1
            result.checkpoint = save_checkpoint(
                run_dir / "best", model, _sidecar(config, preprocessing, result, train, val, started_from)
            )
        _save_last(run_dir, config, data_key, model, optimiser, result, epoch + 1)
        if progress:
            progress(label, epoch + 1, config.epochs)
    if result.checkpoint is None and (run_dir / "best.safetensors").is_file():
        result.checkpoint = run_dir / "best.safetensors"
    return result


def check_init(init: Path, config: CNNTrainConfig) -> dict[str, Any]:
    """The sidecar of the frame-classifier checkpoint `init`, when a run of `config` can start from it;
    `ConfigError` naming the file when its kind, architecture, input size or preprocessing differ."""
    doc = read_sidecar(init)
    if doc.get("kind", "frame-classifier") != "frame-classifier":
        raise ConfigError(f"{init}: not a frame-classifier checkpoint (kind {doc.get('kind')!r})")
    arch = architecture(config.architecture).name
    if doc.get("architecture") != arch:
        raise ConfigError(
            f"{init}: a {doc.get('architecture')} frame CNN cannot initialise a {arch} (choose --arch "
            f"{doc.get('architecture')})"
        )
    theirs = Preprocessing.from_dict(doc["preprocessing"])
    if theirs != config.preprocessing():
        h, w = theirs.input_size
        raise ConfigError(
            f"{init}: its frame CNN reads {h}×{w} px frames (preprocessing {theirs.to_dict()}); a run at "
            f"{config.input_size[0]}×{config.input_size[1]} px with preprocessing "
            f"{config.preprocessing().to_dict()} cannot start from it (choose --input-size {h} and its "
            "preprocessing)"
        )
    return doc


def load_initial_weights(model: Any, init: Path, config: CNNTrainConfig) -> str:
    """Load the frame-classifier checkpoint `init` into `model` (built for `config`, `check_init`);
    returns the weights' SHA-256."""
    check_init(init, config)
    state, doc = load_state(init)
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise ConfigError(
            f"{init}: weights do not fit {config.architecture}: {str(exc).splitlines()[0]}"
        ) from None
    return str(doc.get("weights_sha256") or file_sha256(init.with_suffix(".safetensors")))


def _sidecar(
    config: CNNTrainConfig,
    preprocessing: Preprocessing,
    result: RunResult,
    train: FrameSet,
    val: FrameSet,
    started_from: dict[str, str] | None = None,
) -> dict[str, Any]:
    training: dict[str, Any] = {
        "config": config.to_dict(),
        "train_subjects": sorted(set(train.subjects.tolist())),
        "val_subjects": sorted(set(val.subjects.tolist())),
        "train_frames": train.counts(),
        "val_frames": val.counts(),
    }
    if started_from is not None:
        training["init"] = started_from
    return {
        "kind": "frame-classifier",
        "architecture": architecture(config.architecture).name,
        "classes": list(CLASSES),
        "preprocessing": preprocessing.to_dict(),
        "training": training,
        "metrics": {"val_accuracy": result.val_accuracy, "best_epoch": result.best_epoch},
    }


def _save_last(
    run_dir: Path,
    config: CNNTrainConfig,
    data_key: str,
    model: Any,
    optimiser: Any,
    result: RunResult,
    epoch: int,
) -> None:
    """The state to resume from: model weights, Adam moments (flattened into safetensors) and the history."""
    import torch

    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    for i, state in optimiser.state_dict()["state"].items():
        for name, value in state.items():
            tensors[f"optim.{i}.{name}"] = torch.as_tensor(value).reshape(-1) if name == "step" else value
    save_tensors(
        run_dir / "last",
        tensors,
        {
            "kind": "training-state",
            "key": config.key(),
            "data": data_key,
            "epoch": epoch,
            "history": result.history,
            "best_epoch": result.best_epoch,
            "val_accuracy": result.val_accuracy,
        },
    )


def _resume(
    run_dir: Path,
    config: CNNTrainConfig,
    data_key: str,
    model: Any,
    optimiser: Any,
    scheduler: Any,
    result: RunResult,
) -> int:
    last = run_dir / "last.safetensors"
    if not last.is_file():
        return 0
    try:
        saved = TrainingStateSidecar.from_dict(read_sidecar(last), sidecar_of(last))
    except (DocumentError, KeyError) as exc:
        logger.warning("%s: the saved run cannot be resumed (%s); starting again", run_dir, exc)
        return 0
    if saved.key != config.key() or saved.data != data_key:
        logger.info("%s: settings or subjects changed since the saved run; starting again", run_dir)
        return 0
    state, _ = load_state(last)
    model.load_state_dict({k[len("model.") :]: v for k, v in state.items() if k.startswith("model.")})
    optim_state = optimiser.state_dict()
    for key, value in state.items():
        if key.startswith("optim."):
            _, i, name = key.split(".", 2)
            optim_state["state"].setdefault(int(i), {})[name] = value.reshape(()) if name == "step" else value
    optimiser.load_state_dict(optim_state)
    epoch = saved.epoch
    scheduler.last_epoch = epoch
    for group in optimiser.param_groups:
        group["lr"] = config.lr * config.lr_gamma ** (epoch // config.lr_step_epochs)
    result.history = [dict(h) for h in saved.history]
    result.best_epoch = saved.best_epoch
    result.val_accuracy = -1.0 if saved.val_accuracy is None else saved.val_accuracy
    result.resumed_from = epoch
    if (run_dir / "best.safetensors").is_file():
        result.checkpoint = run_dir / "best.safetensors"
    logger.info("%s: resuming after epoch %d", run_dir, epoch)
    return epoch


def confusion(true: Int64Array, pred: Int64Array) -> list[list[int]]:
    """2×2 counts, rows = true class (gap, vertebra), columns = predicted class."""
    return [
        [int(np.sum((true == t) & (pred == p))) for p in range(len(CLASSES))] for t in range(len(CLASSES))
    ]


def evaluate_checkpoint(path: Path, frames: FrameSet) -> dict[str, Any]:
    """Accuracy and confusion matrix of a saved model on `frames` (the held-out test subjects)."""
    import torch

    state, doc = load_state(path)
    model = build_frame_model(doc["architecture"], mode="random")
    model.load_state_dict(state)
    preprocessing = Preprocessing.from_dict(doc["preprocessing"])
    x, y = _tensors(frames, preprocessing)
    with torch.inference_mode():
        acc, pred = accuracy(model, x, y)
    return {
        "accuracy": acc,
        "confusion": confusion(frames.classes, pred),
        "n": len(frames),
        "model_sha256": file_sha256(path),
        "subjects": sorted(set(frames.subjects.tolist())),
    }

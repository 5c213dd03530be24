"""Scoring ultrasound frames with a trained frame CNN: per-frame vertebra probabilities, streamed in batches.

`load_frame_model` rebuilds the architecture named in a checkpoint's sidecar and loads its safetensors
weights (nothing is ever unpickled). `score_frames` streams a `FrameStream` through the network in batches
under `torch.inference_mode()`, optionally scoring only every `stride`-th frame and interpolating the others
in time; memory stays at one batch whatever the recording's length.

Default `ScoringConfig`: batch 32, stride 3, the checkpoint's input size. On a 2-core CPU this keeps a
ResNet18 at 224 px at ~2x the 30 fps acquisition rate (DenseNet121 ~1x; VGG11-bn needs a 128 px checkpoint);
after the ultrasound signal's low-pass the stride changes the signal by at most ~0.01 (simulated, 'paper'
filter) to 0.03 (the real CSV scan's CNN output) in probability, and moves no clear peak by more than 1 mm.
Measurements: benchmarks/README.md, "Frame scoring".
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError
from ..io.session import Frame, FrameStream, ScalarTrack
from ..log import logger
from .checkpoint import file_sha256, load_state
from .frames import CLASSES, Preprocessing, architecture, build_frame_model

if TYPE_CHECKING:
    import torch

Int64Array = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
Progress = Callable[[int, int], None]

DEFAULT_STRIDE = 3
"""Score every 3rd frame by default (see the module docstring for why)."""
VERTEBRA = "vertebra"
_PICKLE_SUFFIXES = (".pt", ".pth", ".ckpt", ".pkl", ".pickle", ".bin", ".tar")


def _cpu_count() -> int:
    return os.cpu_count() or 1


@dataclass(frozen=True)
class ScoringConfig:
    """How frames are scored. Every field is recorded with the scores."""

    batch_size: int = 32
    """Frames per forward pass."""
    stride: int = DEFAULT_STRIDE
    """Score every `stride`-th frame (and always the last); the others are interpolated in time."""
    input_size: tuple[int, int] | None = None
    """(height, width) [px] override of the network input; None: the checkpoint's preprocessing."""
    threads: int = field(default_factory=_cpu_count)
    """Torch intra-op threads while scoring (restored afterwards)."""
    device: str = "auto"
    """'auto' (CUDA when available, else CPU), 'cpu', 'cuda' or 'cuda:N'."""
    optimize: bool = True
    """Fold batch norms into the convolutions before them, run channels-last (outputs equal to ~1e-6)."""

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be at least 1, got {self.batch_size}")
        if self.stride < 1:
            raise ConfigError(f"stride must be at least 1, got {self.stride}")
        if self.threads < 1:
            raise ConfigError(f"threads must be at least 1, got {self.threads}")
        if self.input_size is not None and (len(self.input_size) != 2 or min(self.input_size) < 8):
            raise ConfigError(f"input_size must be (height, width) of at least 8 px, got {self.input_size}")

    def to_dict(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["input_size"] = list(self.input_size) if self.input_size else None
        return doc


@dataclass(frozen=True)
class FrameModel:
    """A frame classifier ready to score: the network (eval mode) and what travels with its weights.

    The module is treated as read-only: `score_frames` caches an optimised copy per device and setting.
    """

    module: Any
    """The `torch.nn.Module`, in eval mode, on the CPU."""
    preprocessing: Preprocessing
    architecture: str
    classes: tuple[str, ...]
    sidecar: dict[str, Any]
    weights_sha256: str
    path: Path | None = None
    positive_class: str = VERTEBRA
    """The class whose probability `score_frames` returns ('vertebra'; 'facet' for the facet classifier)."""
    _prepared: dict[tuple[str, bool], Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def vertebra_index(self) -> int:
        """Index of the 'vertebra' class in the network output."""
        return self.classes.index(VERTEBRA)

    @property
    def positive_index(self) -> int:
        """Index of `positive_class` in the network output (the column `score_frames` returns)."""
        return self.classes.index(self.positive_class)

    def describe(self) -> dict[str, Any]:
        """A JSON-ready record for reports (no weights)."""
        return {
            "architecture": self.architecture,
            "classes": list(self.classes),
            "preprocessing": self.preprocessing.to_dict(),
            "weights_sha256": self.weights_sha256,
            "path": str(self.path) if self.path else None,
            "positive_class": self.positive_class,
        }


@dataclass(frozen=True)
class FrameScores:
    """Vertebra probability of the scored frames, and the times of all frames of the stream."""

    t_ns: Int64Array
    """Times [ns] of the scored frames (every `stride`-th frame and the last)."""
    probability: FloatArray
    """Vertebra probability [0, 1] of each scored frame."""
    frame_t_ns: Int64Array
    """Times [ns] of every frame of the stream."""
    stride: int
    config: dict[str, Any]
    model: dict[str, Any]

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def probability_at(self, t_ns: npt.ArrayLike) -> FloatArray:
        """Probability at times `t_ns` [ns], linear between scored frames, held constant beyond them."""
        t = np.asarray(t_ns, dtype=np.int64)
        if len(self.t_ns) == 0:
            return np.full(t.shape, np.nan)
        origin = self.t_ns[0]
        known = (self.t_ns - origin).astype(np.float64)
        return np.asarray(
            np.interp((t - origin).astype(np.float64), known, self.probability), dtype=np.float64
        )

    def per_frame(self) -> FloatArray:
        """Probability at every frame of the stream (interpolated where the stride skipped a frame)."""
        return self.probability_at(self.frame_t_ns)

    def to_track(self, name: str = "vertebra_probability") -> ScalarTrack:
        """The per-frame probabilities as a `ScalarTrack` (what a precomputed stream looks like)."""
        return ScalarTrack(t_ns=self.frame_t_ns.copy(), values=self.per_frame(), name=name, topic="scored")


def _refuse_pickle(path: Path) -> None:
    suffix = path.suffix.lower()
    if suffix in _PICKLE_SUFFIXES:
        raise ConfigError(
            f"{path}: a pickle-based PyTorch checkpoint ({suffix}); spinefuse never unpickles model files "
            "(unpickling runs arbitrary code). Give a safetensors checkpoint with its JSON sidecar "
            "(model.safetensors + model.json, as spinefuse's training writes)"
        )
    weights = path.with_suffix(".safetensors")
    if weights.is_file():
        with weights.open("rb") as f:
            head = f.read(9)
        if head[:2] == b"PK" or head[:1] == b"\x80" or (len(head) == 9 and head[8:9] != b"{"):
            raise ConfigError(
                f"{weights}: not a safetensors file (it looks like a pickle or zip archive, e.g. a renamed "
                "torch.save file); spinefuse never unpickles model files"
            )


def load_frame_model(path: str | Path, *, positive_class: str = VERTEBRA) -> FrameModel:
    """Load a frame classifier from `path` (.safetensors, its .json sidecar, or the stem of both).

    The sidecar names the architecture, classes and preprocessing; the weights must match its hash.
    `positive_class` (one of the sidecar's classes) is the class `score_frames` gives the probability of.
    Pickle-based files (.pt, .pth, ...) are refused with a `ConfigError`.
    """
    path = Path(path)
    _refuse_pickle(path)
    weights = path.with_suffix(".safetensors")
    state, doc = load_state(weights)
    name = doc.get("architecture")
    if not isinstance(name, str):
        raise ConfigError(
            f"{weights}: the sidecar names no 'architecture' (one of resnet18, densenet121, ...)"
        )
    classes = tuple(str(c) for c in doc.get("classes", CLASSES))
    if positive_class not in classes:
        raise ConfigError(
            f"{weights}: the sidecar's classes {list(classes)} have no {positive_class!r} class"
        )
    if "preprocessing" not in doc:
        raise ConfigError(f"{weights}: the sidecar has no 'preprocessing' (input size, normalisation)")
    try:
        preprocessing = Preprocessing.from_dict(doc["preprocessing"])
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ConfigError(f"{weights}: unreadable 'preprocessing' in the sidecar ({exc})") from exc
    arch = architecture(name)
    module = build_frame_model(arch.name, mode="random", num_classes=len(classes))
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(
            f"{weights}: the weights do not fit a {arch.name} with {len(classes)} classes ({first})"
        ) from exc
    module.eval()
    sha = str(doc.get("weights_sha256") or file_sha256(weights))
    return FrameModel(module, preprocessing, arch.name, classes, doc, sha, weights, positive_class)


def resolve_device(device: str) -> str:
    """'auto' → 'cuda' when torch sees a GPU, else 'cpu'; other names are checked and returned."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu" or device.startswith("cuda"):
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ConfigError(f"device {device!r} asked for, but torch sees no CUDA GPU")
        return device
    raise ConfigError(f"unknown device {device!r} (auto, cpu, cuda, cuda:N)")


def _prepared_module(model: FrameModel, device: str, optimize: bool) -> Any:
    """The network to run on `device`: the model's own module, or an optimised copy (cached per model)."""
    key = (device, optimize)
    if key in model._prepared:
        return model._prepared[key]
    import torch

    module = model.module
    if optimize:
        try:
            from torch.fx.experimental.optimization import fuse

            module = fuse(module)  # a copy with conv → batch-norm pairs folded (eval semantics)
        except Exception as exc:  # untraceable modules score unfused
            logger.debug("batch-norm folding skipped for %s: %s", model.architecture, exc)
        module = module.to(memory_format=torch.channels_last) if module is not model.module else module
    if device != "cpu":
        module = (module if module is not model.module else _copy(module)).to(device)
    module.eval()
    model._prepared[key] = module
    return module


def _copy(module: Any) -> Any:
    import copy

    return copy.deepcopy(module)


def _strided(frames: FrameStream, stride: int) -> Iterator[tuple[int, Frame]]:
    """(index, frame) of every `stride`-th frame and of the last one, streaming."""
    n = len(frames)
    for i, frame in enumerate(frames):
        if i % stride == 0 or i == n - 1:
            yield i, frame


def score_frames(
    model: FrameModel,
    frames: FrameStream,
    config: ScoringConfig | None = None,
    *,
    progress: Progress | None = None,
) -> FrameScores:
    """Probability (softmax) of the model's `positive_class` ('vertebra' unless the model was loaded for
    another class) of every `config.stride`-th frame of `frames`, in batches.

    `progress(done, total)` is called after each batch with the number of stream frames passed so far.
    """
    scorer = IncrementalScorer(model, config)
    n = len(frames)
    with _torch_threads(scorer.config.threads):
        batch: list[Frame] = []
        for index, frame in _strided(frames, scorer.config.stride):
            batch.append(frame)
            if len(batch) == scorer.config.batch_size:
                scorer.score_batch(batch)
                batch = []
                if progress:
                    progress(index + 1, n)
        if batch:
            scorer.score_batch(batch)
        if progress:
            progress(n, n)
    return scorer.scores(frames.t_ns)


@contextmanager
def _torch_threads(threads: int) -> Iterator[None]:
    """Torch intra-op threads set to `threads` inside, restored afterwards."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _run(
    net: Any, preprocessing: Preprocessing, batch: list[Frame], column: int, device: str, channels_last: bool
) -> FloatArray:
    import torch

    x: torch.Tensor = preprocessing.batch([f.image for f in batch])
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    if device != "cpu":
        x = x.to(device, non_blocking=True)
    logits = net(x)
    p = torch.softmax(logits.float(), dim=1)[:, column]
    return np.asarray(p.cpu().numpy(), dtype=np.float64)


class IncrementalScorer:
    """Scores frames as they arrive (online use) or batch by batch (`score_frames`), keeping what it scored.

    `offer(frame, index)` scores the frame when `index` is a multiple of the stride; `finish(frames)` scores
    the stream's last frame if it was skipped and returns the `FrameScores` of the whole stream, the same
    frames as `score_frames` with the same stride (probabilities equal to ~1e-6: batches differ).
    """

    def __init__(self, model: FrameModel, config: ScoringConfig | None = None) -> None:
        self.model = model
        self.config = config or ScoringConfig()
        self.device = resolve_device(self.config.device)
        self._net = _prepared_module(model, self.device, self.config.optimize)
        self._preprocessing = model.preprocessing
        if self.config.input_size is not None:
            size = (int(self.config.input_size[0]), int(self.config.input_size[1]))
            self._preprocessing = replace(self._preprocessing, input_size=size)
        self._times: list[int] = []
        self._probs: list[FloatArray] = []

    def score_batch(self, batch: list[Frame]) -> FloatArray:
        """Probabilities of `batch` (one forward pass), kept with their times. Torch threads as they are."""
        import torch

        with torch.inference_mode():
            p = _run(
                self._net,
                self._preprocessing,
                batch,
                self.model.positive_index,
                self.device,
                self.config.optimize,
            )
        self._times.extend(f.t_ns for f in batch)
        self._probs.append(p)
        return p

    def offer(self, frame: Frame, index: int) -> float | None:
        """Score frame `index` of the stream if the stride asks for it; its probability, or None."""
        if index % self.config.stride:
            return None
        with _torch_threads(self.config.threads):
            return float(self.score_batch([frame])[0])

    def scores(self, frame_t_ns: npt.ArrayLike) -> FrameScores:
        """The frames scored so far, as `FrameScores` over the stream's frames up to now (`frame_t_ns`)."""
        return FrameScores(
            t_ns=np.asarray(self._times, dtype=np.int64),
            probability=np.concatenate(self._probs) if self._probs else np.empty(0, dtype=np.float64),
            frame_t_ns=np.asarray(frame_t_ns, dtype=np.int64).copy(),
            stride=self.config.stride,
            config=self.config.to_dict()
            | {"device": self.device, "input_size": list(self._preprocessing.input_size)},
            model=self.model.describe(),
        )

    def finish(self, frames: FrameStream) -> FrameScores:
        """Score the last frame if the stride skipped it; the scores of the whole stream."""
        n = len(frames)
        if (
            n
            and (n - 1) % self.config.stride
            and (not self._times or self._times[-1] != int(frames.t_ns[n - 1]))
        ):
            with _torch_threads(self.config.threads):
                self.score_batch([frames[n - 1]])
        return self.scores(frames.t_ns)

"""Scoring ultrasound frames with a trained frame CNN: per-frame vertebra probabilities, streamed in batches.

`load_frame_model` rebuilds the architecture named in a checkpoint's sidecar and loads its safetensors
weights (nothing is ever unpickled). `score_frames` streams a `FrameStream` through the network in batches,
optionally scoring only every `stride`-th frame and interpolating the others in time; only the scored frames
are decoded, a background thread decodes and preprocesses the next batches while the network runs, and
memory stays at a few batches whatever the recording's length. The network runs on the backend
`models.backends` picks (torch on a CUDA GPU; OpenVINO, else ONNX Runtime, else torch on the CPU).

Default `ScoringConfig`: batch 32, stride 3, the checkpoint's input size. On a 2-core CPU this keeps a
ResNet18 at 224 px at ~2x the 30 fps acquisition rate (DenseNet121 ~1x; VGG11-bn needs a 128 px checkpoint);
after the ultrasound signal's low-pass the stride changes the signal by at most ~0.01 (simulated, 'paper'
filter) to 0.03 (the real CSV scan's CNN output) in probability, and moves no clear peak by more than 1 mm.
Measurements: benchmarks/README.md, "Frame scoring".
"""

from __future__ import annotations

import os
import queue
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import asdict, dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError
from ..io.session import Frame, FrameStream, ScalarTrack
from ..log import logger
from ..progress import CountProgress
from . import SHIPPED_BUNDLE
from .backends import (
    BACKENDS,
    OnnxRuntimeRunner,
    OpenVinoRunner,
    Precision,
    Runner,
    TorchRunner,
    check_int8_model,
    export_dir,
    export_onnx,
    int8_path,
    select_backend,
)
from .checkpoint import FrameSidecar, file_sha256, load_state, sidecar_of
from .frame_model import VERTEBRA, FrameModel
from .frames import Preprocessing, architecture, build_frame_model

Int64Array = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

DEFAULT_STRIDE = 3
"""Score every 3rd frame by default (see the module docstring for why)."""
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
    """Torch: fold batch norms into the convolutions before them, run channels-last (outputs equal ~1e-6)."""
    backend: str = "auto"
    """'auto', 'torch', 'openvino' or 'onnxruntime' (`models.backends`: order and fallbacks)."""
    precision: Precision = "fp32"
    """'int8' runs the model's int8 model (a bundle's `frame_cnn.int8.onnx`, else the export cache's;
    `backends.quantize_frame_model`) where there is one, with OpenVINO or ONNX Runtime; else fp32 (says
    why)."""
    gpu_batch_size: int = 128
    """Frames per forward pass on a CUDA device (`batch_size` is the CPU's)."""
    prefetch: int = 2
    """Batches decoded and preprocessed ahead by a background thread while the network runs; 0: none."""
    export_root: str | None = None
    """Folder of the cached ONNX exports; None: `backends.export_root()`."""

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be at least 1, got {self.batch_size}")
        if self.gpu_batch_size < 1:
            raise ConfigError(f"gpu_batch_size must be at least 1, got {self.gpu_batch_size}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"unknown backend {self.backend!r} (one of {', '.join(BACKENDS)})")
        if self.precision not in ("fp32", "int8"):
            raise ConfigError(f"precision must be 'fp32' or 'int8', got {self.precision!r}")
        if self.prefetch < 0:
            raise ConfigError(f"prefetch must be 0 or more batches, got {self.prefetch}")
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
    state, doc = load_state(weights, framework="numpy")  # torch only once the network is built
    sidecar = FrameSidecar.from_dict(doc, sidecar_of(weights))  # architecture, preprocessing: schema-checked
    classes = sidecar.class_names
    if positive_class not in classes:
        raise ConfigError(
            f"{weights}: the sidecar's classes {list(classes)} have no {positive_class!r} class"
        )
    preprocessing = sidecar.preprocessing
    arch = architecture(sidecar.architecture)

    def build() -> Any:
        import torch

        module = build_frame_model(arch.name, mode="random", num_classes=len(classes))
        try:
            module.load_state_dict({k: torch.from_numpy(v) for k, v in state.items()}, strict=True)
        except RuntimeError as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ConfigError(
                f"{weights}: the weights do not fit a {arch.name} with {len(classes)} classes ({first})"
            ) from exc
        return module.eval()

    sha = sidecar.weights_sha256 or file_sha256(weights)
    model = FrameModel(
        None, preprocessing, arch.name, classes, sidecar, sha, weights, positive_class, loader=build
    )
    if not (export_dir(model, preprocessing.input_size) / "model.onnx").is_file():
        # no export of these weights yet: build now, so that weights that do not fit fail at loading
        model = replace(model, module=build(), loader=None)
    return model


NVIDIA_DRIVER = Path("/proc/driver/nvidia/version")
"""Present where an NVIDIA kernel driver is loaded (Linux)."""


def cuda_may_be_present() -> bool:
    """Whether a CUDA GPU could be here, without importing torch: an NVIDIA driver is loaded
    (`NVIDIA_DRIVER`) or the CUDA driver library (libcuda) can be found."""
    return NVIDIA_DRIVER.exists() or _libcuda_found()


@cache
def _libcuda_found() -> bool:
    """Whether libcuda can be found; looked up once per process (`find_library` runs `ldconfig`, ~15 ms,
    and every scorer resolves its device)."""
    import ctypes.util

    return ctypes.util.find_library("cuda") is not None


def resolve_device(device: str) -> str:
    """'auto' → 'cuda' when torch sees a GPU, else 'cpu' (torch is imported only when `cuda_may_be_present`);
    other names are checked and returned."""
    if device == "auto":
        if not cuda_may_be_present():
            return "cpu"
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu":
        return device
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"device {device!r} asked for, but torch sees no CUDA GPU")
        return device
    raise ConfigError(f"unknown device {device!r} (auto, cpu, cuda, cuda:N)")


def _prepared_module(model: FrameModel, device: str, optimize: bool) -> Any:
    """The network to run on `device`: the model's own module, or an optimised copy (cached per model)."""
    key = (device, optimize)
    if key in model._prepared:
        return model._prepared[key]
    import torch

    module = original = model.network()
    if optimize:
        try:
            from torch.fx.experimental.optimization import fuse

            module = fuse(module)  # a copy with conv → batch-norm pairs folded (eval semantics)
        except Exception as exc:  # untraceable modules score unfused
            logger.debug("batch-norm folding skipped for %s: %s", model.architecture, exc)
        module = module.to(memory_format=torch.channels_last) if module is not original else module
    if device != "cpu":
        module = (module if module is not original else _copy(module)).to(device)
    module.eval()
    model._prepared[key] = module
    return module


def _copy(module: Any) -> Any:
    import copy

    return copy.deepcopy(module)


def _strided_indices(n: int, stride: int) -> list[int]:
    """Every `stride`-th index of `n` frames and the last one."""
    indices = list(range(0, n, stride))
    if n and indices[-1] != n - 1:
        indices.append(n - 1)
    return indices


_DONE = object()


def _prefetched(items: Iterator[Any], depth: int) -> Iterator[Any]:
    """`items`, produced by a background thread up to `depth` ahead (bounded queue); `depth` 0: inline.
    An exception of the producer is raised here; stopping early stops the producer."""
    if depth == 0:
        yield from items
        return
    slots: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def produce() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        slots.put((item, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            slots.put((_DONE, None))
        except BaseException as exc:  # handed to the consumer, which raises it
            slots.put((_DONE, exc))

    worker = threading.Thread(target=produce, name="spinefuse-frame-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item, error = slots.get()
            if item is _DONE:
                if error is not None:
                    raise error
                return
            yield item
    finally:
        stop.set()
        while worker.is_alive():  # unblock a producer waiting on a full queue
            with suppress(queue.Empty):
                slots.get(timeout=0.1)


def score_frames(
    model: FrameModel,
    frames: FrameStream,
    config: ScoringConfig | None = None,
    *,
    progress: CountProgress | None = None,
) -> FrameScores:
    """Probability (softmax) of the model's `positive_class` ('vertebra' unless the model was loaded for
    another class) of every `config.stride`-th frame of `frames`, in batches.

    Only the scored frames are decoded (by index where the reader allows it), each once; decoding and
    preprocessing run `config.prefetch` batches ahead in a background thread while the network runs.
    `progress(done, total)` is called after each batch with the number of stream frames passed so far.
    """
    scorer = IncrementalScorer(model, config)
    n = len(frames)
    indices = _strided_indices(n, scorer.config.stride)
    size = scorer.batch_size

    def batches() -> Iterator[tuple[int, list[int], Any]]:
        times: list[int] = []
        images: list[Any] = []
        for k, frame in enumerate(frames.iter_indices(indices)):
            times.append(frame.t_ns)
            images.append(frame.image)
            if len(images) == size or k == len(indices) - 1:
                yield indices[k], times, scorer.runner.prepare(images)
                times, images = [], []

    with torch_threads(scorer.config.threads), _one_blas_thread(scorer.runner.backend != "torch"):
        for last, times, prepared in _prefetched(batches(), scorer.config.prefetch):
            scorer.score_prepared(times, prepared)
            if progress and last != n - 1:
                progress(last + 1, n)
        if progress:
            progress(n, n)
    return scorer.scores(frames.t_ns)


@contextmanager
def torch_threads(threads: int | None, *, restore: bool = True) -> Iterator[None]:
    """Torch intra-op threads set to `threads` inside (restored afterwards when `restore`); nothing when
    `threads` is None or torch is not imported (the network runs on another backend, and torch is not
    loaded for this)."""
    if threads is None or "torch" not in sys.modules:
        yield
        return
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        if restore:
            torch.set_num_threads(previous)


@contextmanager
def _one_blas_thread(enabled: bool) -> Iterator[None]:
    """numpy's BLAS limited to one thread inside, when `enabled`: while OpenVINO or ONNX Runtime run the
    network on every core, the numpy preprocessing's BLAS threads only compete with it (idle OpenBLAS
    threads spin). Measured at 224 px with OpenVINO int8: frame scoring 8.2 → 7.5 s for a 60-s session
    (benchmarks/README.md). Nothing without threadpoolctl."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        enabled = False
    if not enabled:
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _softmax_column(logits: npt.NDArray[np.float32], column: int) -> FloatArray:
    z = logits.astype(np.float64)
    z -= z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return np.asarray(e[:, column] / e.sum(axis=1), dtype=np.float64)


def _int8_choice(
    model: FrameModel, preprocessing: Preprocessing, root: Path | None, reasons: list[str]
) -> tuple[Path, str] | None:
    """The int8 model to run: the model's own (a bundle's) when it matches these weights, else the export
    cache's; None (fp32 runs) when there is neither. Why the first choices were passed over goes to
    `reasons`."""
    attached, why = check_int8_model(model, preprocessing.input_size)
    if attached is not None:
        return attached, "int8"
    if why:
        reasons.append(why)
    cached = int8_path(model, preprocessing.input_size, root)
    if cached.is_file():
        if why:
            reasons.append(f"using the export cache's int8 model {cached}")
        return cached, "int8"
    bundle_has = "the bundle's cannot be used" if model.int8_model else "none in the bundle"
    folder = model.path.parent if model.path is not None else "BUNDLE"
    how = f"`spinefuse train quantize {folder} --calibration RECORDING`"
    if model.path is not None and model.path.parent.resolve() == SHIPPED_BUNDLE:
        how = f"a copy of the shipped bundle (cp -r {folder} MODELS), `spinefuse train quantize MODELS "
        how += "--calibration RECORDING`, then --models MODELS"
    reasons.append(
        f"no int8 model of these weights ({bundle_has}, none cached at {cached}); running fp32 (make one "
        f"with {how})"
    )
    return None


def make_runner(model: FrameModel, config: ScoringConfig, preprocessing: Preprocessing) -> tuple[Runner, str]:
    """The runner `config` asks for on this machine, and why it differs from the request ('' if not)."""
    device = resolve_device(config.device)
    choice = select_backend(config.backend, device, model.architecture)
    reasons = [choice.reason] if choice.reason else []
    if choice.backend in ("openvino", "onnxruntime"):
        root = Path(config.export_root) if config.export_root else None
        try:
            path, precision = export_onnx(model, preprocessing.input_size, root), "fp32"
            if config.precision == "int8":
                path, precision = _int8_choice(model, preprocessing, root, reasons) or (path, precision)
            runner: Runner
            if choice.backend == "openvino":
                cache = export_dir(model, preprocessing.input_size, root) / "openvino-cache"
                runner = OpenVinoRunner(path, preprocessing, config.threads, precision, cache)  # type: ignore[arg-type]
            else:
                runner = OnnxRuntimeRunner(path, preprocessing, config.threads, precision)  # type: ignore[arg-type]
            return runner, "; ".join(reasons)
        except Exception as exc:  # export or compilation failed: torch runs the module itself
            reasons.append(
                f"backend {choice.backend!r} could not run {model.architecture} ({exc}); using torch"
            )
    elif config.precision == "int8":
        reasons.append("int8 runs with openvino or onnxruntime only; running torch fp32")
    module = _prepared_module(model, device, config.optimize)
    if device != "cpu":
        import torch

        torch.backends.cudnn.benchmark = True  # fixed input size: let cuDNN pick its fastest kernels
    return TorchRunner(module, device, preprocessing, config.optimize), "; ".join(reasons)


_reuse = threading.local()
"""`reusing_runners`' cache of this thread: key → (model, runner, note)."""


@contextmanager
def reusing_runners() -> Iterator[None]:
    """Inside (on this thread, nested freely): every scorer reuses the runner made before for the same
    model object and the same backend settings, instead of making one per recording (`make_runner`:
    compiling the export, 0.04–0.25 s; building the torch module, seconds). A warm cohort worker scores
    many sessions this way. Runners made with a fallback note are not kept (what was missing may appear)."""
    outer = getattr(_reuse, "runners", None)
    reuse_runners()
    try:
        yield
    finally:
        if outer is None:
            _reuse.runners = None


def reuse_runners() -> None:
    """`reusing_runners` from now on, for the rest of this thread (a pool worker's initializer)."""
    if getattr(_reuse, "runners", None) is None:
        _reuse.runners = {}


def _runner_for(model: FrameModel, config: ScoringConfig, preprocessing: Preprocessing) -> tuple[Runner, str]:
    """`make_runner`, or inside `reusing_runners` the runner it made before for these settings."""
    kept: dict[tuple[Any, ...], tuple[FrameModel, Runner, str]] | None = getattr(_reuse, "runners", None)
    if kept is None:
        return make_runner(model, config, preprocessing)
    key = (
        id(model),
        config.backend,
        config.device,
        config.precision,
        config.threads,
        config.optimize,
        config.export_root,
        preprocessing,
    )
    hit = kept.get(key)
    if hit is not None and hit[0] is model:
        return hit[1], hit[2]
    runner, note = make_runner(model, config, preprocessing)
    if not note:
        kept[key] = (model, runner, note)
    return runner, note


class IncrementalScorer:
    """Scores frames as they arrive (online use) or batch by batch (`score_frames`), keeping what it scored.

    `offer(frame, index)` scores the frame when `index` is a multiple of the stride; `finish(frames)` scores
    the stream's last frame if it was skipped and returns the `FrameScores` of the whole stream, the same
    frames as `score_frames` with the same stride (probabilities equal to ~1e-6: batches differ).
    The network runs on the backend `make_runner` picks (logged when it is not the one asked for).
    """

    def __init__(self, model: FrameModel, config: ScoringConfig | None = None) -> None:
        self.model = model
        self.config = config or ScoringConfig()
        preprocessing = model.preprocessing
        if self.config.input_size is not None:
            size = (int(self.config.input_size[0]), int(self.config.input_size[1]))
            preprocessing = replace(preprocessing, input_size=size)
        self._preprocessing = preprocessing
        self.runner, self.backend_note = _runner_for(model, self.config, preprocessing)
        if self.backend_note:
            log = logger.info if self.config.backend == "auto" else logger.warning
            log("frame scoring: %s", self.backend_note)
        self.device = self.runner.device
        self._times: list[int] = []
        self._probs: list[FloatArray] = []

    @property
    def batch_size(self) -> int:
        """Frames per forward pass on this scorer's device."""
        return self.config.batch_size if self.device == "cpu" else self.config.gpu_batch_size

    def score_prepared(self, times: list[int], prepared: Any) -> FloatArray:
        """Probabilities of a batch `runner.prepare` made from the frames at `times`, kept with them."""
        p = _softmax_column(self.runner.run(prepared), self.model.positive_index)
        self._times.extend(times)
        self._probs.append(p)
        return p

    def score_batch(self, batch: list[Frame]) -> FloatArray:
        """Probabilities of `batch` (one forward pass), kept with their times. Torch threads as they are."""
        return self.score_prepared([f.t_ns for f in batch], self.runner.prepare([f.image for f in batch]))

    def offer(self, frame: Frame, index: int, *, last: bool = False) -> float | None:
        """Score frame `index` of the stream if the stride asks for it, or if it is the `last` (then
        `finish` need not read it again); its probability, or None."""
        if index % self.config.stride and not last:
            return None
        with torch_threads(self.config.threads):
            return float(self.score_batch([frame])[0])

    def scores(self, frame_t_ns: npt.ArrayLike) -> FrameScores:
        """The frames scored so far, as `FrameScores` over the stream's frames up to now (`frame_t_ns`)."""
        return FrameScores(
            t_ns=np.asarray(self._times, dtype=np.int64),
            probability=np.concatenate(self._probs) if self._probs else np.empty(0, dtype=np.float64),
            frame_t_ns=np.asarray(frame_t_ns, dtype=np.int64).copy(),
            stride=self.config.stride,
            config=self.config.to_dict()
            | {"input_size": list(self._preprocessing.input_size)}
            | self.runner.describe()
            | {"backend_requested": self.config.backend, "backend_note": self.backend_note},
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
            with torch_threads(self.config.threads):
                self.score_batch([frames[n - 1]])
        return self.scores(frames.t_ns)

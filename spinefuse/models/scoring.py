"""Scoring ultrasound frames with a trained frame CNN: per-frame vertebra probabilities, streamed in batches.

`score_frames` streams a `FrameStream` through the network (`models.loading.load_frame_model`) in batches,
optionally scoring only every `stride`-th frame and interpolating the others in time; only the scored frames
are decoded, a background thread (`models.prefetch`) decodes and preprocesses the next batches while the
network runs, and memory stays at a few batches whatever the recording's length. The network runs on the
backend `models.runners.make_runner` picks (torch on a CUDA GPU; OpenVINO, else ONNX Runtime, else torch on
the CPU); `IncrementalScorer` scores frames as they arrive.

Default `ScoringConfig`: batch 32, stride 3, the checkpoint's input size. On a 2-core CPU this keeps a
ResNet18 at 224 px at ~2x the 30 fps acquisition rate (DenseNet121 ~1x; VGG11-bn needs a 128 px checkpoint);
after the ultrasound signal's low-pass the stride changes the signal by at most ~0.01 (simulated, 'paper'
filter) to 0.03 (the real CSV scan's CNN output) in probability, and moves no clear peak by more than 1 mm.
Measurements: benchmarks/README.md, "Frame scoring".
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import Float32Array, FloatArray, Int64Array
from ..io.session import Frame, FrameStream, ScalarTrack
from ..log import logger
from ..progress import CountProgress
from .backends import Runner
from .frame_model import FrameModel
from .frames import Preprocessing
from .prefetch import prefetched
from .runners import make_runner, one_blas_thread, torch_threads
from .scoring_config import ScoringConfig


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


def strided_indices(n: int, stride: int) -> list[int]:
    """Every `stride`-th index of `n` frames and the last one."""
    indices = list(range(0, n, stride))
    if n and indices[-1] != n - 1:
        indices.append(n - 1)
    return indices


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
    indices = strided_indices(n, scorer.config.stride)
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

    with torch_threads(scorer.config.threads), one_blas_thread(scorer.runner.backend != "torch"):
        for last, times, prepared in prefetched(batches(), scorer.config.prefetch):
            scorer.score_prepared(times, prepared)
            if progress and last != n - 1:
                progress(last + 1, n)
        if progress:
            progress(n, n)
    return scorer.scores(frames.t_ns)


def _softmax_column(logits: Float32Array, column: int) -> FloatArray:
    z = logits.astype(np.float64)
    z -= z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return np.asarray(e[:, column] / e.sum(axis=1), dtype=np.float64)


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

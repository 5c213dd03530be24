"""How frames are scored: `ScoringConfig` (batch sizes, stride, input size, device, backend, precision).

Every field is recorded with the scores; `models.scoring` explains the defaults.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import ClassVar

from ..config import Config
from ..errors import ConfigError
from .backends import BACKENDS, Precision

DEFAULT_STRIDE = 3
"""Score every 3rd frame by default (`models.scoring` says why)."""


def _cpu_count() -> int:
    return os.cpu_count() or 1


@dataclass(frozen=True)
class ScoringConfig(Config):
    """How frames are scored. Every field is recorded with the scores (tuples as lists)."""

    DICT_LISTS: ClassVar[bool] = True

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

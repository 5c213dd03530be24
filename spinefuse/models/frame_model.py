"""A loaded frame classifier (`FrameModel`): the network and what travels with its weights."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .checkpoint import FrameSidecar
from .frames import Preprocessing

VERTEBRA = "vertebra"
"""The class whose probability the frame CNN's US signal is made of."""


@dataclass(frozen=True)
class FrameModel:
    """A frame classifier ready to score: the network (eval mode) and what travels with its weights.

    The module is treated as read-only: `score_frames` caches an optimised copy per device and setting.
    """

    module: Any
    """The `torch.nn.Module`, in eval mode, on the CPU; None when `load_frame_model` deferred building it
    (an ONNX export of these weights is cached): `network()` builds it on first use."""
    preprocessing: Preprocessing
    architecture: str
    classes: tuple[str, ...]
    sidecar: FrameSidecar
    weights_sha256: str
    path: Path | None = None
    positive_class: str = VERTEBRA
    """The class whose probability `score_frames` returns ('vertebra'; 'facet' for the facet classifier)."""
    _prepared: dict[tuple[str, bool], Any] = field(default_factory=dict, repr=False, compare=False)
    loader: Callable[[], Any] | None = field(default=None, repr=False, compare=False)
    """Builds the module when `module` is None (set by `load_frame_model`)."""
    int8_model: Path | None = field(default=None, compare=False)
    """An int8 ONNX model of these weights (a bundle's `frame_cnn.int8.onnx`, `spinefuse train quantize`)
    that `precision='int8'` runs when its sidecar matches (`backends.check_int8_model`); None: none."""

    def network(self) -> Any:
        """The torch module: `module`, or built by `loader` on first use (then kept)."""
        if self.module is not None:
            return self.module
        key = ("module", False)
        if key not in self._prepared:
            if self.loader is None:
                raise ConfigError(f"frame model {self.architecture}: no module and nothing to build it from")
            self._prepared[key] = self.loader()
        return self._prepared[key]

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
            "int8_model": str(self.int8_model) if self.int8_model else None,
        }

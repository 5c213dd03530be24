"""The MS-TCN's architecture (`MSTCNConfig`) and its eval-mode forward pass in numpy: what analysis runs.

`NumpyMSTCN` computes exactly what `models.mstcn.MSTCN` (the torch network that training uses) computes in
eval mode, from the same safetensors weights, without importing torch: per stage a 1×1 convolution to the
feature maps, the dilated residual layers (dilated convolution, kernel 3, padding = dilation → ReLU → 1×1
convolution → + input, × mask; dropout is off), a 1×1 convolution to the classes × mask; stage s > 1 takes
the softmax over the classes of stage s − 1, × mask. float32 throughout, like torch. A dilated convolution
is one matrix product of its three taps (stacked, M×3M) with the zero-padded input shifted by −d, 0 and +d.

The products run on one BLAS thread (`_one_blas_thread`): a multi-threaded BLAS rounds differently with
another thread count, so without it a cohort's pool workers (one BLAS thread each) and a serial run (one
per core) gave confidences differing in the last bits. The matrices are small (M = 64, T ≤ a few 1000).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..arrays import Float32Array
from ..config import Config
from ..errors import ConfigError


@cache
def _blas_controller() -> Any:
    """threadpoolctl's controller of this process's thread pools (made once: ~ms), or None without it."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        return None
    return ThreadpoolController()


@contextmanager
def _one_blas_thread() -> Iterator[None]:
    """numpy's BLAS on one thread inside (the same rounding whatever the process's thread count)."""
    controller = _blas_controller()
    if controller is None:
        yield
        return
    with controller.limit(limits=1, user_api="blas"):
        yield


@dataclass(frozen=True)
class MSTCNConfig(Config):
    """Architecture of the fusion network."""

    in_channels: int = 2
    n_classes: int = 7
    n_stages: int = 3
    n_layers: int = 9
    n_maps: int = 32
    dropout: float = 0.5

    @property
    def receptive_field(self) -> int:
        """Samples one output of a single stage sees: 1 + 2 × (1 + 2 + … + 2^(L−1))."""
        return 1 + 2 * ((1 << self.n_layers) - 1)

    def weight_shapes(self) -> dict[str, tuple[int, ...]]:
        """Name → shape of every tensor of the network's state (the torch module's `state_dict` names)."""
        shapes: dict[str, tuple[int, ...]] = {}
        maps = self.n_maps
        for s in range(self.n_stages):
            stage = f"stages.{s}"
            inputs = self.in_channels if s == 0 else self.n_classes
            shapes[f"{stage}.conv_in.weight"] = (maps, inputs, 1)
            shapes[f"{stage}.conv_in.bias"] = (maps,)
            for k in range(self.n_layers):
                layer = f"{stage}.layers.{k}"
                shapes[f"{layer}.conv_dilated.weight"] = (maps, maps, 3)
                shapes[f"{layer}.conv_dilated.bias"] = (maps,)
                shapes[f"{layer}.conv_1x1.weight"] = (maps, maps, 1)
                shapes[f"{layer}.conv_1x1.bias"] = (maps,)
            shapes[f"{stage}.conv_out.weight"] = (self.n_classes, maps, 1)
            shapes[f"{stage}.conv_out.bias"] = (self.n_classes,)
        return shapes


class _Conv(NamedTuple):
    """A 1-D convolution as a matrix product: weight out×(taps·in), bias out×1."""

    weight: Float32Array
    bias: Float32Array


class _Layer(NamedTuple):
    dilation: int
    dilated: _Conv
    """Taps stacked along the inputs: columns [0, M) see x[t − d], [M, 2M) x[t], [2M, 3M) x[t + d]."""
    pointwise: _Conv


class _Stage(NamedTuple):
    conv_in: _Conv
    layers: tuple[_Layer, ...]
    conv_out: _Conv


def _conv(state: Mapping[str, Float32Array], name: str) -> _Conv:
    weight = state[f"{name}.weight"]  # out × in × taps (torch's Conv1d layout)
    stacked = np.ascontiguousarray(weight.transpose(0, 2, 1).reshape(weight.shape[0], -1), dtype=np.float32)
    return _Conv(stacked, np.ascontiguousarray(state[f"{name}.bias"], dtype=np.float32)[:, None])


def _softmax_classes(z: Float32Array) -> Float32Array:
    """Softmax over axis 1 (the classes) in float32."""
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return np.asarray(e / e.sum(axis=1, keepdims=True), dtype=np.float32)


@dataclass(frozen=True, eq=False)
class NumpyMSTCN:
    """The eval-mode MS-TCN on numpy arrays. `network(x, mask)`: x N×C×T, mask N×1×T (or 1×1×T; None: all
    valid) → logits stages×N×classes×T, float32."""

    config: MSTCNConfig
    stages: tuple[_Stage, ...]

    @classmethod
    def from_state(cls, config: MSTCNConfig, state: Mapping[str, npt.NDArray[Any]]) -> NumpyMSTCN:
        """The network of `config` with the tensors of `state` (named as the torch module's `state_dict`);
        `ConfigError` naming the tensors that are missing, unexpected or of the wrong shape."""
        shapes = config.weight_shapes()
        problems = [f"missing {k}" for k in shapes if k not in state]
        problems += [f"unexpected {k}" for k in state if k not in shapes]
        problems += [
            f"{k} is {tuple(state[k].shape)}, not {shape}"
            for k, shape in shapes.items()
            if k in state and tuple(state[k].shape) != shape
        ]
        if problems:
            more = f" and {len(problems) - 3} more" if len(problems) > 3 else ""
            raise ConfigError("; ".join(problems[:3]) + more)
        weights = {k: np.asarray(v, dtype=np.float32) for k, v in state.items()}
        stages = tuple(
            _Stage(
                _conv(weights, f"stages.{s}.conv_in"),
                tuple(
                    _Layer(
                        2**k,
                        _conv(weights, f"stages.{s}.layers.{k}.conv_dilated"),
                        _conv(weights, f"stages.{s}.layers.{k}.conv_1x1"),
                    )
                    for k in range(config.n_layers)
                ),
                _conv(weights, f"stages.{s}.conv_out"),
            )
            for s in range(config.n_stages)
        )
        return cls(config, stages)

    def __call__(self, x: npt.ArrayLike, mask: npt.ArrayLike | None = None) -> Float32Array:
        inputs = np.asarray(x, dtype=np.float32)
        if inputs.ndim != 3 or inputs.shape[1] != self.config.in_channels:
            raise ConfigError(
                f"MS-TCN input must be N×{self.config.in_channels}×T, got shape {tuple(inputs.shape)}"
            )
        m = np.ones_like(inputs[:, :1]) if mask is None else np.asarray(mask, dtype=np.float32)
        outputs = []
        out = inputs
        with _one_blas_thread():
            for k, stage in enumerate(self.stages):
                out = self._stage(stage, out if k == 0 else _softmax_classes(out) * m, m)
                outputs.append(out)
        return np.stack(outputs)

    @staticmethod
    def _stage(stage: _Stage, x: Float32Array, mask: Float32Array) -> Float32Array:
        w, b = stage.conv_in
        h = w @ x + b
        n, maps, t = h.shape
        for layer in stage.layers:
            d = layer.dilation
            padded = np.zeros((n, maps, t + 2 * d), dtype=np.float32)
            padded[:, :, d : d + t] = h
            taps = np.concatenate([padded[:, :, :t], h, padded[:, :, 2 * d :]], axis=1)  # N × 3M × T
            z = layer.dilated.weight @ taps + layer.dilated.bias
            np.maximum(z, 0.0, out=z)
            h = (h + (layer.pointwise.weight @ z + layer.pointwise.bias)) * mask
        w, b = stage.conv_out
        return np.asarray((w @ h + b) * mask, dtype=np.float32)

"""Bilinear resizing of frames in numpy, equal to torch's `F.interpolate(mode='bilinear',
align_corners=False)` (with and without `antialias`) to float32 rounding: frame preprocessing without torch.

Bilinear resizing is separable: out = Wh · image · Wwᵀ with one weight matrix per axis (output × input
pixels, each row summing to 1), built once per (input size, output size, antialias) and cached. The
matrices are banded (an output pixel reads a few neighbouring input pixels), so each is applied as a few
dense blocks of about `BLOCK_OUTPUTS` output pixels and the input pixels they read: at 800×600 → 224×224 a
tenth of the multiplications of the full matrices (measured: benchmarks/README.md, "Frame preprocessing").

* Without antialias: output pixel i reads source coordinate s = (i + 0.5)·scale − 0.5 (scale = input /
  output size), clamped at 0; weights 1 − λ and λ on pixels ⌊s⌋ and ⌊s⌋ + 1 (the last pixel repeated at the
  border), λ = s − ⌊s⌋.
* With antialias (torch's rule, a PIL-like filter): a triangle filter centred on c = (i + 0.5)·scale whose
  support is scale pixels either side when downscaling (1 when upscaling), its argument divided by scale
  when downscaling; input pixels j from ⌊c − support + 0.5⌋ to ⌊c + support + 0.5⌋ (within the image)
  weigh tri((j − c + 0.5) / max(scale, 1)), normalised to sum 1 per output pixel.

Index and weight arithmetic is float32, as torch does it for float32 frames.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from ..arrays import Float32Array

BLOCK_OUTPUTS = 16
"""Output pixels per dense block of a banded weight matrix."""


def _plain_weights(n_in: int, n_out: int) -> Float32Array:
    scale = np.float32(n_in) / np.float32(n_out)
    i = np.arange(n_out, dtype=np.float32)
    src = np.maximum(scale * (i + np.float32(0.5)) - np.float32(0.5), np.float32(0.0))
    lo = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
    lam = np.clip(src - lo.astype(np.float32), np.float32(0.0), np.float32(1.0))
    hi = np.where(lo < n_in - 1, lo + 1, lo)
    weights = np.zeros((n_out, n_in), dtype=np.float32)
    rows = np.arange(n_out)
    np.add.at(weights, (rows, lo), np.float32(1.0) - lam)
    np.add.at(weights, (rows, hi), lam)
    return weights


def _antialias_weights(n_in: int, n_out: int) -> Float32Array:
    scale = np.float32(n_in) / np.float32(n_out)
    support = scale if scale >= 1.0 else np.float32(1.0)
    inv = np.float32(1.0) / scale if scale >= 1.0 else np.float32(1.0)
    weights = np.zeros((n_out, n_in), dtype=np.float32)
    for i in range(n_out):
        centre = scale * (np.float32(i) + np.float32(0.5))
        start = max(int(centre - support + np.float32(0.5)), 0)  # int(): toward zero, as torch's cast
        stop = min(int(centre + support + np.float32(0.5)), n_in)
        j = np.arange(start, stop, dtype=np.float32)
        w = np.maximum(np.float32(1.0) - np.abs((j - centre + np.float32(0.5)) * inv), np.float32(0.0))
        weights[i, start:stop] = w / w.sum(dtype=np.float32)  # the nearest pixel weighs > 0
    return weights


@lru_cache(maxsize=64)
def resize_weights(n_in: int, n_out: int, antialias: bool) -> Float32Array:
    """The n_out × n_in weight matrix resizing one axis from `n_in` to `n_out` pixels (read-only, cached)."""
    weights = _antialias_weights(n_in, n_out) if antialias else _plain_weights(n_in, n_out)
    weights.setflags(write=False)
    return weights


class _Block(NamedTuple):
    """Output pixels [out_start, out_stop) read input pixels [in_start, in_stop) with `weights`
    (inputs × outputs: the block of the weight matrix, transposed)."""

    out_start: int
    out_stop: int
    in_start: int
    in_stop: int
    weights: Float32Array


@lru_cache(maxsize=64)
def _blocks(n_in: int, n_out: int, antialias: bool) -> tuple[_Block, ...]:
    matrix = resize_weights(n_in, n_out, antialias)
    blocks = []
    for start in range(0, n_out, BLOCK_OUTPUTS):
        stop = min(start + BLOCK_OUTPUTS, n_out)
        used = np.flatnonzero(matrix[start:stop].any(axis=0))  # every row has a nonzero weight
        first, last = int(used[0]), int(used[-1]) + 1
        block = np.ascontiguousarray(matrix[start:stop, first:last].T)
        block.setflags(write=False)
        blocks.append(_Block(start, stop, first, last, block))
    return tuple(blocks)


def resize_bilinear(images: Float32Array, size: tuple[int, int], *, antialias: bool) -> Float32Array:
    """N×H×W float32 frames resized to N×`size` (height, width) [px] (see the module docstring)."""
    x = np.asarray(images, dtype=np.float32)
    n, h, w = x.shape
    out_h, out_w = size
    flat = x.reshape(n * h, w)
    across = np.empty((n * h, out_w), dtype=np.float32)  # width first, as torch
    for b in _blocks(w, out_w, antialias):
        np.matmul(flat[:, b.in_start : b.in_stop], b.weights, out=across[:, b.out_start : b.out_stop])
    rows = across.reshape(n, h, out_w)
    out = np.empty((n, out_h, out_w), dtype=np.float32)
    for b in _blocks(h, out_h, antialias):
        out[:, b.out_start : b.out_stop] = np.matmul(b.weights.T, rows[:, b.in_start : b.in_stop])
    return out

"""A training-free bone cue per B-mode frame, from the physics of bone: a bright reflector with an acoustic
shadow beneath it, and how deep it lies on the midline.

Bone reflects almost all of the incident energy and passes none: a bone surface is a bright echo with a dark
acoustic shadow beneath it. In a transverse view over a spinous process that surface lies on the midline
and shallow (the process tip); over an interspinous gap the first strong echo on the midline lies deeper
(the laminae, the vertebral body through the gap) and the shadows are narrower. Per frame (after
`models.frame_region` preparation):

1. the frame is averaged to a `rows` × `cols` grid of blocks, and its gray levels divided by its
   `bright_percentile`-th percentile (clipped to 1): brightness R;
2. the shadow beneath each block: the mean brightness S over `shadow_fraction` of the image depth below
   it, after skipping `gap_fraction` (the echo's own thickness); a simplified scan-line attenuation
   estimate in the spirit of ultrasound confidence maps (Karamalis et al., Medical Image Analysis 2012)
   and of the shadow term of Hacihaliloglu's bone enhancement, not either method itself;
3. bone evidence per block E = R · max(0, 1 − S / R): bright, with little energy below it;
4. per column of the midline band (the central `midline_fraction` of the width), the block of greatest
   evidence, its evidence e(x) and depth d(x) (fraction of the image depth);
5. the cue is the `band_quantile` of e(x) · (1 − d(x)) over the band: high (towards 1) for a shallow,
   bright reflector with a shadow beneath it on the midline, low for a deep first echo or none.

No training and no parameter fitted to any data set: the values above are the physical reasoning's
defaults, fixed before any comparison. `examples/real_frames.py` draws the cue on real frames;
`bone_cue_comparison` in `examples/bone_cue_study.py` compares it with the frame CNN on simulated sessions.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..config import Config
from ..errors import InputError
from ..io.session import FrameStream, ScalarTrack
from ..progress import CountProgress


@dataclass(frozen=True)
class BoneCueConfig(Config):
    """Settings of the bone cue (see the module docstring). Fractions are of the image's height or width."""

    rows: int = 64
    """Blocks along the depth of the working grid."""
    cols: int = 48
    """Blocks across the width of the working grid."""
    bright_percentile: float = 99.0
    """Brightness is gray level over this percentile of the frame."""
    gap_fraction: float = 0.03
    """Depth skipped below a block before its shadow is measured (the echo's thickness) [fraction]."""
    shadow_fraction: float = 0.25
    """Depth over which the shadow beneath a block is averaged [fraction]."""
    midline_fraction: float = 0.5
    """Central fraction of the width searched for the reflector."""
    band_quantile: float = 0.75
    """Quantile of the per-column cue over the band (a process covers a fifth to half of it)."""
    skip_top_fraction: float = 0.02
    """Rows at the top (the probe face) not searched [fraction]."""

    def __post_init__(self) -> None:
        if self.rows < 8 or self.cols < 4:
            raise InputError(f"the working grid must be at least 8 × 4 blocks, got {self.rows} × {self.cols}")
        for name in ("gap_fraction", "shadow_fraction", "midline_fraction", "band_quantile"):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise InputError(f"{name} must lie in (0, 1], got {value}")


class FrameCue(NamedTuple):
    """The bone cue of one frame and what it was read from."""

    cue: float
    """Bone cue [0, 1]: shallow bright reflector with a shadow on the midline → high."""
    depth_fraction: float
    """Depth of the midline reflector the cue came from [fraction of the image depth]; NaN without one."""
    evidence: float
    """Its bone evidence [0, 1] (brightness × shadow contrast)."""
    column_depth: FloatArray
    """Per block column: depth of the strongest reflector [fraction of the depth]."""
    column_evidence: FloatArray
    """Per block column: its bone evidence [0, 1]."""
    band: tuple[int, int]
    """(start, stop) block columns of the midline band."""


def _blocks(gray: FloatArray, rows: int, cols: int) -> FloatArray:
    """`gray` averaged to at most `rows` × `cols` blocks (fewer where the image is smaller)."""
    h, w = gray.shape
    r, c = min(rows, h), min(cols, w)
    ri = np.linspace(0, h, r + 1).astype(int)
    ci = np.linspace(0, w, c + 1).astype(int)
    sums = np.add.reduceat(np.add.reduceat(gray, ri[:-1], axis=0), ci[:-1], axis=1)
    counts = np.outer(np.diff(ri), np.diff(ci))
    return np.asarray(sums / counts, dtype=np.float64)


def _gray(image: npt.NDArray[Any]) -> FloatArray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    return np.asarray(img, dtype=np.float64)


def frame_cue(image: npt.NDArray[Any], config: BoneCueConfig | None = None) -> FrameCue:
    """The bone cue of one prepared frame (H×W gray or H×W×3; see the module docstring)."""
    config = config or BoneCueConfig()
    gray = _gray(image)
    if gray.ndim != 2 or min(gray.shape) < 4:
        raise InputError(f"a frame must be an image of at least 4 × 4 px, got shape {gray.shape}")
    blocks = _blocks(gray, config.rows, config.cols)
    top = float(np.percentile(gray, config.bright_percentile))
    r = np.clip(blocks / top, 0.0, 1.0) if top > 0 else np.zeros_like(blocks)
    n_rows, n_cols = r.shape
    gap = max(1, round(config.gap_fraction * n_rows))
    span = max(1, round(config.shadow_fraction * n_rows))
    suffix = np.vstack([np.cumsum(r[::-1], axis=0)[::-1], np.zeros((1, n_cols))])  # suffix[y] = Σ r[y:]
    y = np.arange(n_rows)
    lo = np.minimum(y + gap, n_rows)
    hi = np.minimum(lo + span, n_rows)
    count = (hi - lo)[:, None].astype(np.float64)
    below = np.where(count > 0, (suffix[lo] - suffix[hi]) / np.maximum(count, 1.0), r)  # nothing below: none
    contrast = np.clip(1.0 - below / np.maximum(r, 1e-6), 0.0, 1.0)
    evidence = r * contrast
    evidence[: max(1, round(config.skip_top_fraction * n_rows))] = 0.0
    best = np.argmax(evidence, axis=0)
    col_ev = evidence[best, np.arange(n_cols)]
    col_depth = (best + 0.5) / n_rows
    half = config.midline_fraction * n_cols / 2.0
    band = (max(0, int(np.floor(n_cols / 2.0 - half))), min(n_cols, int(np.ceil(n_cols / 2.0 + half))))
    score = col_ev[band[0] : band[1]] * (1.0 - col_depth[band[0] : band[1]])
    cue = float(np.quantile(score, config.band_quantile))
    k = band[0] + int(np.argmin(np.abs(score - cue)))
    return FrameCue(
        cue=float(np.clip(cue, 0.0, 1.0)),
        depth_fraction=float(col_depth[k]) if col_ev[k] > 0 else float("nan"),
        evidence=float(col_ev[k]),
        column_depth=col_depth,
        column_evidence=col_ev,
        band=band,
    )


def frame_cues(images: Iterable[npt.NDArray[Any]], config: BoneCueConfig | None = None) -> FloatArray:
    """The bone cue [0, 1] of each image."""
    config = config or BoneCueConfig()
    return np.asarray([frame_cue(img, config).cue for img in images], dtype=np.float64)


def bone_cue_track(
    frames: FrameStream,
    config: BoneCueConfig | None = None,
    *,
    stride: int = 1,
    progress: CountProgress | None = None,
) -> ScalarTrack:
    """The bone cue of every `stride`-th frame of `frames` (and the last), linear in time between them,
    as a per-frame `ScalarTrack` named 'bone_cue': what `signals.ultrasound.ultrasound_signal_from_track`
    turns into an ultrasound signal beside (or instead of) the frame CNN's probability. Frames are read
    one at a time (memory does not grow with the recording)."""
    if stride < 1:
        raise InputError(f"stride must be at least 1, got {stride}")
    config = config or BoneCueConfig()
    n = len(frames)
    if n == 0:
        raise InputError("no frames to compute the bone cue of")
    indices: Sequence[int] = sorted({*range(0, n, stride), n - 1})
    values = np.empty(len(indices), dtype=np.float64)
    for k, frame in enumerate(frames.iter_indices(indices)):
        values[k] = frame_cue(frame.image, config).cue
        if progress and k % 32 == 31:
            progress(indices[k] + 1, n)
    if progress:
        progress(n, n)
    t = frames.t_ns
    picked = t[np.asarray(indices)]
    per_frame = np.interp((t - t[0]).astype(np.float64), (picked - t[0]).astype(np.float64), values)
    return ScalarTrack(t_ns=t.copy(), values=per_frame, name="bone_cue", topic="bone_cue")

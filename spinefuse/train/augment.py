"""Appearance and placement augmentation of B-mode frames while the frame CNN trains.

A recipe trained on one subject per family sees a handful of gains, depths and probe placements; the
frames of another scanner differ in exactly these. Each training batch is therefore redrawn, frame by
frame, on the resized grayscale frames in [0, 1] (before `Preprocessing.normalise`):

* **zoom and shift**: a depth or field-of-view setting and the probe off the midline; the frame is scaled
  about its centre by a factor in `zoom` and shifted by up to `shift` of its size along each axis (what
  falls outside the recorded image is black, as a letterbox is);
* **mirror**: a transverse view of the spine is left–right symmetric, so a mirrored frame is as likely;
* **gamma, contrast and gain**: the log-compressed display's dynamic range and gain, drawn as a gamma
  curve, a factor about the frame's mean and an offset of the display level;
* **noise**: additive Gaussian noise of standard deviation up to `noise_std` (electronic noise, another
  speckle texture).

The ranges are generic for B-mode (a ±0.15 display offset ≈ a ±8 dB gain change at a 55 dB display
range); they were set before any study ran and are not fitted to one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar

from ..config import Config
from ..errors import ConfigError


@dataclass(frozen=True)
class FrameAugmentation(Config):
    """The ranges each training frame's augmentation is drawn from (uniformly)."""

    DICT_LISTS: ClassVar[bool] = True

    zoom: tuple[float, float] = (0.85, 1.15)
    """Scale factor about the frame centre (> 1 magnifies)."""
    shift: float = 0.1
    """Largest shift along each axis, as a share of the frame's size."""
    mirror_probability: float = 0.5
    gamma: tuple[float, float] = (0.7, 1.4)
    contrast: tuple[float, float] = (0.7, 1.3)
    """Factor of the deviations from the frame's mean intensity."""
    gain: tuple[float, float] = (-0.15, 0.15)
    """Offset of the display level (intensities in [0, 1])."""
    noise_std: float = 0.04
    """Largest standard deviation of the additive noise (intensities in [0, 1])."""

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> FrameAugmentation:
        """The augmentation a checkpoint's training record holds (`to_dict`: ranges as lists)."""
        known = {f.name for f in fields(cls)}
        values: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in doc.items() if k in known
        }
        return cls(**values)

    def __post_init__(self) -> None:
        for name in ("zoom", "gamma", "contrast", "gain"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ConfigError(f"augmentation {name} range ({lo}, {hi}) runs backwards")
        if self.zoom[0] <= 0 or self.gamma[0] <= 0 or self.contrast[0] < 0:
            raise ConfigError("augmentation zoom and gamma must be positive and contrast non-negative")
        if not 0.0 <= self.mirror_probability <= 1.0 or self.shift < 0 or self.noise_std < 0:
            raise ConfigError("augmentation mirror probability must lie in [0, 1]; shift and noise ≥ 0")


def augment_frames(x: Any, config: FrameAugmentation, generator: Any) -> Any:
    """A redrawn copy of the frames `x` (float32 tensor N×1×H×W in [0, 1]), drawn with the torch
    `generator` (the same generator state gives the same frames)."""
    import torch
    import torch.nn.functional as F  # noqa: N812

    n = x.shape[0]

    def uniform(lo: float, hi: float) -> Any:
        return lo + (hi - lo) * torch.rand(n, generator=generator)

    zoom = uniform(*config.zoom)
    mirror = torch.where(torch.rand(n, generator=generator) < config.mirror_probability, -1.0, 1.0)
    shift = (2.0 * torch.rand(n, 2, generator=generator) - 1.0) * (2.0 * config.shift)
    theta = torch.zeros(n, 2, 3)
    theta[:, 0, 0] = mirror / zoom
    theta[:, 1, 1] = 1.0 / zoom
    theta[:, :, 2] = shift  # affine_grid's coordinates span [-1, 1]: a shift of s of the size is 2·s
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    out = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    view = (n, 1, 1, 1)
    out = out.clamp(0.0, 1.0) ** uniform(*config.gamma).view(view)
    mean = out.mean(dim=(2, 3), keepdim=True)
    out = mean + (out - mean) * uniform(*config.contrast).view(view) + uniform(*config.gain).view(view)
    sigma = config.noise_std * torch.rand(n, generator=generator).view(view)
    out = out + sigma * torch.randn(out.shape, generator=generator)
    return out.clamp(0.0, 1.0)

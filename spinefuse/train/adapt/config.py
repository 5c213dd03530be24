"""The recipe of adapting a bundle to a lab's unlabelled scans (`train.adapt`)."""

from __future__ import annotations

from dataclasses import dataclass

from ...config import Config
from ...errors import ConfigError


@dataclass(frozen=True)
class AdaptConfig(Config):
    """The recipe of `train.adapt.run.adapt_bundle` (recorded in bundle.json `trained_on.recipe`)."""

    epochs: int = 4
    """Fine-tuning epochs of the frame CNN."""
    lr: float = 2e-4
    """Adam learning rate of the frame CNN's fine-tuning (from-scratch training uses 5e-4)."""
    batch_size: int = 32
    max_frames_per_class: int | None = 600
    """Pseudo-labelled frames per class and part (adapt, validate) at most (class-balanced)."""
    margin_mm: float = 1.0
    """Frames within this distance [mm] of a level boundary are left out (`train.data.frame_classes`)."""
    min_levels: int = 2
    """Levels the force-only localiser must find (none abstained) for a recording to be pseudo-labelled;
    two at least, so that there are gap frames between them."""
    val_fraction: float = 0.34
    """Share of the pseudo-labelled subjects that validate (at least one; at least one adapts)."""
    localiser_epochs: int = 20
    """Fine-tuning epochs of the US-only localiser on the adapted CNN's signals; 0: not fine-tuned."""
    localiser_lr: float = 2e-4
    seed: int = 0
    threads: int | None = None
    """Torch CPU threads (None: torch's default)."""

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ConfigError(f"adaptation needs at least 1 frame-CNN epoch, not {self.epochs}")
        if self.min_levels < 2:
            raise ConfigError(
                f"min_levels must be at least 2 (gap frames lie between levels), not {self.min_levels}"
            )
        if not 0.0 < self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction must lie strictly between 0 and 1, not {self.val_fraction}")
        if self.localiser_epochs < 0:
            raise ConfigError(f"localiser_epochs cannot be negative ({self.localiser_epochs})")

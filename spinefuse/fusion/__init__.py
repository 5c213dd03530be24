"""Level localisation from the signals along the spine: sequences, trained localisers, model bundles.

`sequence`: the two-channel input of one session. `localiser`: running a trained MS-TCN (classes,
confidence, which modality was relied on). `bundle`: a folder of models that `analyze` uses together.
"""

from __future__ import annotations

from .localiser import (
    LevelEstimate,
    Localisation,
    LocaliseConfig,
    Localiser,
    load_localiser,
    localise,
)
from .sequence import CHANNELS, VARIANTS, Sequence1D, Variant, make_sequence, predict

__all__ = [
    "CHANNELS",
    "VARIANTS",
    "LevelEstimate",
    "Localisation",
    "LocaliseConfig",
    "Localiser",
    "Sequence1D",
    "Variant",
    "load_localiser",
    "localise",
    "make_sequence",
    "predict",
]

"""Level localisation from the signals along the spine: sequences, trained localisers, model bundles.

`sequence`: the two-channel input of one session. `localiser`: running a trained MS-TCN (classes,
confidence, which modality was relied on). `bundle`: a folder of models that `analyze` uses together.
"""

from __future__ import annotations

from ..levels.scheme import TRUSTED_FIRST, Method
from .localiser import (
    LevelEstimate,
    Localisation,
    LocaliseConfig,
    Localiser,
    load_localiser,
    localise,
)
from .sequence import CHANNELS, Sequence1D, make_sequence, predict

__all__ = [
    "CHANNELS",
    "TRUSTED_FIRST",
    "LevelEstimate",
    "Localisation",
    "LocaliseConfig",
    "Localiser",
    "Method",
    "Sequence1D",
    "load_localiser",
    "localise",
    "make_sequence",
    "predict",
]

"""Models: the per-frame CNNs, the MS-TCN level localiser, frame scoring, and their checkpoints."""

from __future__ import annotations

from pathlib import Path

SHIPPED_BUNDLE = Path(__file__).resolve().parent / "default_bundle"
"""Where the package installs the default bundle's files (package data of this package). Only the location
lives here, since `models.runners` (below `fusion`) names it in its int8 advice; `fusion.bundle` finds,
loads, writes and fingerprints bundles, the shipped one included."""

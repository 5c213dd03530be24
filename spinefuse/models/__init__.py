"""Models: the per-frame CNNs, the MS-TCN level localiser, frame scoring, and their checkpoints."""

from pathlib import Path

SHIPPED_BUNDLE = Path(__file__).resolve().parent / "default_bundle"
"""The default bundle installed with the package (package data; `fusion.bundle` finds and loads it)."""

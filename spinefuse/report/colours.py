"""Colours of the report: one per lumbar level (the same in the figure and the HTML tables) and signal."""

from __future__ import annotations

LEVEL_COLOURS: dict[str, str] = {
    "L5": "#1b9e77",
    "L4": "#d95f02",
    "L3": "#7570b3",
    "L2": "#e7298a",
    "L1": "#66a61e",
}
"""Colour of each level's bars (ColorBrewer Dark2), caudal to cranial."""
SIGNAL_COLOURS: dict[str, str] = {"force": "#1f4e79", "us": "#b8860b"}
"""Colour of the force and ultrasound signal curves."""

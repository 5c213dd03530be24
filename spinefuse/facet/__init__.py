"""The facet application: the left and right facet-joint planes of a paramedian-sagittal sweep.

`evaluate`: picking the two planes from per-frame facet probabilities along the sweep, the side
convention, each plane's error [mm] against the labels and the paper's facet table.
`detect`: `detect_facets`, one sweep → facet probability per frame (a facet classifier) → the two planes
with where the probe was in the robot base frame [m]; `locate_facets`, the planes from scores already made.
`train`: the facet / non-facet frame classifier (`spinefuse train facet`) and its scores on held-out
subjects; imported on its own (`spinefuse.facet.train`), it loads the training code.
"""

from __future__ import annotations

from .detect import (
    FACET,
    FacetPlaneResult,
    FacetResult,
    detect_facets,
    frame_positions,
    labelled_facets,
    locate_facets,
)
from .evaluate import (
    CLINICAL_THRESHOLD_MM,
    DEFAULT_MIN_SEPARATION_MM,
    PAPER_FACETS,
    SIDES,
    DetectedPlane,
    FacetTable,
    chance_errors,
    detect_facet_planes,
    facet_errors,
    facet_table,
    first_side_of,
    labelled_positions,
)

__all__ = [
    "CLINICAL_THRESHOLD_MM",
    "DEFAULT_MIN_SEPARATION_MM",
    "FACET",
    "PAPER_FACETS",
    "SIDES",
    "DetectedPlane",
    "FacetPlaneResult",
    "FacetResult",
    "FacetTable",
    "chance_errors",
    "detect_facet_planes",
    "detect_facets",
    "facet_errors",
    "facet_table",
    "first_side_of",
    "frame_positions",
    "labelled_facets",
    "labelled_positions",
    "locate_facets",
]

"""The level vocabulary of spinefuse: the lumbar levels, the methods that locate them, and the per-sample
class scheme of the level localisers.

Label scheme (one class per sample of the spatial grid along the spine, `N_CLASSES` = 7):

| class | name       | meaning                                                                   |
|-------|------------|---------------------------------------------------------------------------|
| 0     | background | before the first labelled lumbar level (sacrum) and past the last one     |
| 1     | L5         | inside L5's labelled extent (its spinous process)                         |
| 2     | L4         | inside L4's labelled extent                                               |
| 3     | L3         | inside L3's labelled extent                                               |
| 4     | L2         | inside L2's labelled extent                                               |
| 5     | L1         | inside L1's labelled extent                                               |
| 6     | gap        | intervertebral gap: between the first and last labelled level, in none    |

Sample i at grid position x_i [mm] lies inside a labelled extent [start_mm, end_mm) when
start_mm ≤ x_i < end_mm. Labels of S1 and T12 (allowed by data_schema) are not lumbar levels: their samples
are background (or gap, if they lie between two lumbar levels). Sample i stands for the grid cell between
the midpoints to its neighbours (± half a step on an equally spaced grid, as `signals.grid.SpatialGrid`), so
a run of samples s … e − 1 spans [edge_s, edge_e) [mm].
"""

from __future__ import annotations

from itertools import pairwise
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..errors import InputError, SchemaError
from ..io.session import Labels, LevelSegment
from ..paper import OVERLAP_THRESHOLD
from .segments import Segment, as_classes, segments_from_classes

Method = Literal["force", "us", "fusion"]
"""A level-locating method: force-only, ultrasound-only or their fusion."""
METHODS: tuple[Method, ...] = ("force", "us", "fusion")
"""The methods, in the order of the paper's tables."""
TRUSTED_FIRST: tuple[Method, ...] = ("fusion", "force", "us")
"""The methods in the order whose levels to act on: fusion when it ran, else force-only, else US-only."""
METHOD_NAMES: dict[str, str] = {"force": "Force", "us": "US", "fusion": "Fusion"}
"""Each method's name in tables and figures."""
MODALITY_NAMES: dict[str, str] = {"force": "force", "us": "ultrasound"}
"""Each input's name in sentences ('the ultrasound signal')."""

BACKGROUND = 0
LEVEL_CLASSES: dict[str, int] = {"L5": 1, "L4": 2, "L3": 3, "L2": 4, "L1": 5}
GAP = 6
N_CLASSES = 7
CLASS_NAMES: tuple[str, ...] = ("background", "L5", "L4", "L3", "L2", "L1", "gap")
"""Name of each class, indexed by class."""
LEVELS: tuple[str, ...] = tuple(LEVEL_CLASSES)
"""The scored lumbar levels, caudal to cranial (the scan's order)."""
LEVEL_BG_CLASSES: tuple[int, ...] = (BACKGROUND, GAP)
"""Classes left out of the segment metrics (F1@k, edit) for level localisation."""
NON_LUMBAR_LEVELS: frozenset[str] = frozenset({"S1", "T12"})
"""Level names data_schema allows that are not scored; their samples are background."""
CORRECT_IOU = OVERLAP_THRESHOLD
"""A level is correct when its IoU is strictly greater than this (and it is not abstained)."""
ALL_ABSTAINED: frozenset[str] = frozenset(LEVEL_CLASSES)
"""`abstained` of a method that abstained as a whole: every level."""


def as_grid(grid_positions_mm: npt.ArrayLike) -> FloatArray:
    """`grid_positions_mm` as a checked 1D float array: non-empty, finite, strictly increasing [mm]."""
    x = np.asarray(grid_positions_mm, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise InputError(f"grid positions must be a non-empty 1D array [mm], got shape {x.shape}")
    if not np.all(np.isfinite(x)) or np.any(np.diff(x) <= 0):
        raise InputError("grid positions [mm] must be finite and strictly increasing")
    return x


def cell_edges_mm(grid_positions_mm: npt.ArrayLike) -> FloatArray:
    """The n + 1 edges [mm] of the cells of n grid samples: midpoints, the outer ones half a step out."""
    x = as_grid(grid_positions_mm)
    if x.size == 1:
        return np.array([x[0], x[0]])
    mid = (x[1:] + x[:-1]) / 2.0
    return np.concatenate(([x[0] - (x[1] - x[0]) / 2.0], mid, [x[-1] + (x[-1] - x[-2]) / 2.0]))


def lumbar_extents(labels: Labels) -> list[tuple[str, float, float]]:
    """The labelled lumbar levels as (level, start_mm, end_mm), sorted along the scan.

    Raises SchemaError for unknown names, missing or empty mm extents, repeated or overlapping levels.
    """
    source = labels.source or "labels"
    out: list[tuple[str, float, float]] = []
    for seg in labels.levels:
        if seg.level in NON_LUMBAR_LEVELS:
            continue
        if seg.level not in LEVEL_CLASSES:
            raise SchemaError(source, [f"unknown level {seg.level!r}; expected one of {', '.join(LEVELS)}"])
        if seg.start_mm is None or seg.end_mm is None:
            raise SchemaError(source, [f"level {seg.level} has no start_mm/end_mm; scoring needs mm extents"])
        start, end = float(seg.start_mm), float(seg.end_mm)
        if not (np.isfinite(start) and np.isfinite(end) and end > start):
            raise SchemaError(source, [f"level {seg.level}: end_mm ({end}) must exceed start_mm ({start})"])
        if any(seg.level == o[0] for o in out):
            raise SchemaError(source, [f"level {seg.level} is labelled more than once"])
        out.append((seg.level, start, end))
    out.sort(key=lambda e: e[1])
    for a, b in pairwise(out):
        if b[1] < a[2]:
            raise SchemaError(source, [f"levels {a[0]} and {b[0]} overlap ({a[2]} > {b[1]} mm)"])
    return out


def labels_to_classes(labels: Labels, grid_positions_mm: npt.ArrayLike) -> Int64Array:
    """The per-sample target class (see the module's label scheme) of the labelled mm extents."""
    x = as_grid(grid_positions_mm)
    out = np.full(x.size, BACKGROUND, dtype=np.int64)
    extents = lumbar_extents(labels)
    if not extents:
        return out
    out[(x >= extents[0][1]) & (x < max(e[2] for e in extents))] = GAP
    for level, start, end in extents:
        out[(x >= start) & (x < end)] = LEVEL_CLASSES[level]
    return out


class PredictedLevel(NamedTuple):
    """The prediction of one level: its chosen run in samples [start, end) and in mm [start_mm, end_mm)."""

    level: str
    start: int
    end: int
    start_mm: float
    end_mm: float
    n_runs: int

    @property
    def centre_mm(self) -> float:
        return (self.start_mm + self.end_mm) / 2.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "level": self.level,
            "start_mm": self.start_mm,
            "end_mm": self.end_mm,
            "start_sample": self.start,
            "end_sample": self.end,
            "n_runs": self.n_runs,
        }


def predicted_levels(
    pred_classes: npt.ArrayLike, grid_positions_mm: npt.ArrayLike, *, min_length: int = 1
) -> dict[str, PredictedLevel]:
    """Each predicted level's longest run (earliest on ties), caudal to cranial by class.

    `min_length` > 1 first merges runs shorter than that many samples (`segments.segments_from_classes`).
    """
    classes = as_classes(pred_classes)
    edges = cell_edges_mm(grid_positions_mm)
    if edges.size != classes.size + 1:
        raise InputError(f"{classes.size} predicted classes for {edges.size - 1} grid positions")
    runs: dict[int, list[Segment]] = {}
    for seg in segments_from_classes(classes, min_length):
        runs.setdefault(seg.label, []).append(seg)
    out: dict[str, PredictedLevel] = {}
    for level, cls in LEVEL_CLASSES.items():
        if cls not in runs:
            continue
        best = max(runs[cls], key=lambda s: (s.length, -s.start))
        out[level] = PredictedLevel(
            level, best.start, best.end, float(edges[best.start]), float(edges[best.end]), len(runs[cls])
        )
    return out


def classes_to_labels(
    pred_classes: npt.ArrayLike, grid_positions_mm: npt.ArrayLike, *, min_length: int = 1, source: str = ""
) -> Labels:
    """Level extents [mm] of a predicted class sequence (the inverse of `labels_to_classes`, per level's
    longest run): on a grid whose cell edges are the labelled boundaries it gives those labels back."""
    found = predicted_levels(pred_classes, grid_positions_mm, min_length=min_length)
    return Labels(
        levels=tuple(LevelSegment(p.level, start_mm=p.start_mm, end_mm=p.end_mm) for p in found.values()),
        source=source,
    )

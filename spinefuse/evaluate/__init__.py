"""Evaluation: segments of per-sample class sequences, MS-TCN metrics and the paper's level scoring.

`segments`: runs of equal class, frame accuracy, edit score and F1@k (yabufarha/ms-tcn semantics).
`levels`: the label scheme of the fusion network, per-level IoU / correct (> 0.5) / distance [mm] and
Table IV.
"""

from __future__ import annotations

from .levels import (
    BACKGROUND,
    CLASS_NAMES,
    GAP,
    LEVEL_BG_CLASSES,
    LEVEL_CLASSES,
    LEVELS,
    N_CLASSES,
    PAPER_TABLE_IV,
    LevelScore,
    PredictedLevel,
    SessionScores,
    TableIV,
    TableIVRow,
    classes_to_labels,
    extra_levels,
    labels_to_classes,
    predicted_levels,
    score_levels,
    score_session,
    table_iv,
)
from .segments import (
    OVERLAPS,
    Segment,
    SegmentCounts,
    edit_score,
    f1_at_k,
    frame_accuracy,
    segment_counts,
    segments_from_classes,
    segments_to_classes,
    smooth_classes,
    sum_counts,
)

__all__ = [
    "BACKGROUND",
    "CLASS_NAMES",
    "GAP",
    "LEVELS",
    "LEVEL_BG_CLASSES",
    "LEVEL_CLASSES",
    "N_CLASSES",
    "OVERLAPS",
    "PAPER_TABLE_IV",
    "LevelScore",
    "PredictedLevel",
    "Segment",
    "SegmentCounts",
    "SessionScores",
    "TableIV",
    "TableIVRow",
    "classes_to_labels",
    "edit_score",
    "extra_levels",
    "f1_at_k",
    "frame_accuracy",
    "labels_to_classes",
    "predicted_levels",
    "score_levels",
    "score_session",
    "segment_counts",
    "segments_from_classes",
    "segments_to_classes",
    "smooth_classes",
    "sum_counts",
    "table_iv",
]

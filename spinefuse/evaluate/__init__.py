"""Evaluation: the paper's level scoring and Table IV (`levels`) and paired comparisons of methods over
subjects (`compare`). The label scheme they score is `spinefuse.levels`."""

from __future__ import annotations

from .levels import (
    PAPER_TABLE_IV,
    LevelScore,
    SessionScores,
    TableIV,
    TableIVRow,
    extra_levels,
    score_levels,
    score_session,
    table_iv,
)

__all__ = [
    "PAPER_TABLE_IV",
    "LevelScore",
    "SessionScores",
    "TableIV",
    "TableIVRow",
    "extra_levels",
    "score_levels",
    "score_session",
    "table_iv",
]

"""The paper's scoring of located levels (Table IV); the label scheme it scores is `spinefuse.levels.scheme`.

Scoring (Tirindelli et al., Table IV):
- The prediction of a level is the run of samples predicted as that level's class. When the level is
  predicted in several runs, the **longest run** is its prediction (the earliest on ties). The union's span
  is not used: one stray sample far away would stretch it over the neighbouring levels and drag its centre,
  whereas the longest run is the single contiguous estimate a user (or the robot) would go to. How many runs
  there were is reported (`LevelScore.n_runs`); `min_length` can merge short runs away first.
- IoU is computed over grid samples: the samples of that run against those of the labelled extent.
- A level is correctly classified when that IoU **exceeds** 0.5 (strictly greater: the paper's "exceeds
  0.5"); IoU = 0.5 exactly is not correct.
- **An abstained level is not found.** A level the localiser reported below its confidence threshold
  (`fusion.localiser.LocaliseConfig.abstain_below`), or every level of a method that abstained as a whole
  (its signal carries no vertebral pattern), is scored `abstained` whatever its IoU: the robot does not go
  to it. Its IoU and distance are still given, so an abstained level that overlapped its label is visible.
- Every labelled level gets one status (`LevelStatus`): `correct` (reported, IoU > 0.5), `wrong`
  (reported, IoU ≤ 0.5), `abstained` (see above) or `missed` (not predicted at all).
- Distance: |centre of the predicted run − centre of the labelled extent| [mm], for every predicted level
  whether correct or not. A level never predicted has IoU 0, is not correct and has no distance.
- Predicted levels that are not labelled in the session are reported separately (`extra_levels`); those
  not abstained are **false positives** (`SessionScores.n_false_positives`): a level named where the scan
  has none labelled (e.g. past the end of a partial scan).
- Frame accuracy is over all 7 classes; F1@k and the edit score over the level classes only
  (`LEVEL_BG_CLASSES` = background and gap are background-like), with MS-TCN semantics (see `segments`).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..errors import InputError
from ..io.session import Labels
from ..levels.scheme import (
    ALL_ABSTAINED,
    CORRECT_IOU,
    LEVEL_BG_CLASSES,
    LEVEL_CLASSES,
    METHOD_NAMES,
    PredictedLevel,
    as_grid,
    labels_to_classes,
    lumbar_extents,
    predicted_levels,
)
from ..levels.segments import (
    OVERLAPS,
    Segment,
    SegmentCounts,
    as_classes,
    edit_score,
    frame_accuracy,
    segment_counts,
    segment_iou,
    smooth_classes,
)
from ..paper import TABLE_IV, LevelResult
from ..table import Table, markdown_table

LevelStatus = Literal["correct", "wrong", "abstained", "missed"]
STATUSES: tuple[LevelStatus, ...] = ("correct", "abstained", "wrong", "missed")
"""The outcomes of a labelled level, in the order tables show them (see the module docstring)."""


class LevelScore(NamedTuple):
    """Score of one labelled level. Extents in mm along the scan; IoU over grid samples. `correct`: reported,
    not abstained and IoU > 0.5; `abstained`: the method reported it below its confidence threshold (or
    abstained as a whole), so it is not found whatever its IoU."""

    level: str
    labelled_mm: tuple[float, float]
    predicted_mm: tuple[float, float] | None
    iou: float
    correct: bool
    distance_mm: float | None
    n_runs: int = 0
    abstained: bool = False

    @property
    def status(self) -> LevelStatus:
        """'correct', 'wrong', 'abstained' or 'missed' (the module docstring)."""
        if self.abstained:
            return "abstained"
        if self.predicted_mm is None:
            return "missed"
        return "correct" if self.correct else "wrong"

    def to_dict(self) -> dict[str, Any]:
        return {
            "level": self.level,
            "labelled_start_mm": self.labelled_mm[0],
            "labelled_end_mm": self.labelled_mm[1],
            "predicted_start_mm": None if self.predicted_mm is None else self.predicted_mm[0],
            "predicted_end_mm": None if self.predicted_mm is None else self.predicted_mm[1],
            "iou": self.iou,
            "correct": self.correct,
            "status": self.status,
            "abstained": self.abstained,
            "distance_mm": self.distance_mm,
            "n_runs": self.n_runs,
        }


def _check_lengths(classes: Int64Array, x: FloatArray) -> None:
    if classes.size != x.size:
        raise InputError(f"{classes.size} predicted classes for {x.size} grid positions")


def score_levels(
    pred_classes: npt.ArrayLike,
    grid_positions_mm: npt.ArrayLike,
    labels: Labels,
    *,
    min_length: int = 1,
    abstained: Collection[str] = (),
) -> list[LevelScore]:
    """Score every labelled lumbar level (sorted along the scan) against a predicted class per grid sample.

    `abstained`: names of the levels the method abstained on (`ALL_ABSTAINED` for a method that abstained
    as a whole); they are scored 'abstained', never correct."""
    classes, x = as_classes(pred_classes), as_grid(grid_positions_mm)
    _check_lengths(classes, x)
    found = predicted_levels(classes, x, min_length=min_length)
    scores: list[LevelScore] = []
    for level, start_mm, end_mm in lumbar_extents(labels):
        inside = np.flatnonzero((x >= start_mm) & (x < end_mm))
        pred = found.get(level)
        declined = level in abstained
        if pred is None:
            scores.append(LevelScore(level, (start_mm, end_mm), None, 0.0, False, None, 0, declined))
            continue
        iou = 0.0
        if inside.size:
            iou = segment_iou(
                Segment(0, pred.start, pred.end), Segment(0, int(inside[0]), int(inside[-1]) + 1)
            )
        distance = abs(pred.centre_mm - (start_mm + end_mm) / 2.0)
        scores.append(
            LevelScore(
                level,
                (start_mm, end_mm),
                (pred.start_mm, pred.end_mm),
                iou,
                iou > CORRECT_IOU and not declined,
                distance,
                pred.n_runs,
                declined,
            )
        )
    return scores


def extra_levels(
    pred_classes: npt.ArrayLike,
    grid_positions_mm: npt.ArrayLike,
    labels: Labels,
    *,
    min_length: int = 1,
) -> list[PredictedLevel]:
    """Predicted lumbar levels that the labels do not contain (their longest runs)."""
    labelled = {e[0] for e in lumbar_extents(labels)}
    found = predicted_levels(pred_classes, grid_positions_mm, min_length=min_length)
    return [p for level, p in found.items() if level not in labelled]


def _k_key(k: float) -> str:
    return f"{k:.2f}"


@dataclass(frozen=True)
class SessionScores:
    """Scores of one session and one method. Frame accuracy [%], F1@k and edit × 100, distances [mm].

    `abstained`: every level the method abstained on, labelled or not (an abstained extra level is not a
    false positive)."""

    levels: tuple[LevelScore, ...]
    extra_levels: tuple[PredictedLevel, ...] = ()
    frame_accuracy: float = float("nan")
    f1_counts: Mapping[float, SegmentCounts] = field(default_factory=dict)
    edit: float = float("nan")
    session: str = ""
    min_length: int = 1
    abstained: frozenset[str] = frozenset()

    @property
    def n_correct(self) -> int:
        return sum(1 for s in self.levels if s.correct)

    @property
    def n_levels(self) -> int:
        return len(self.levels)

    def count(self, status: LevelStatus) -> int:
        """Labelled levels of one status ('correct', 'abstained', 'wrong', 'missed')."""
        return sum(1 for s in self.levels if s.status == status)

    @property
    def n_abstained(self) -> int:
        return self.count("abstained")

    @property
    def n_wrong(self) -> int:
        return self.count("wrong")

    @property
    def n_missed(self) -> int:
        return self.count("missed")

    @property
    def false_positives(self) -> tuple[PredictedLevel, ...]:
        """Reported (not abstained) levels that the session's labels do not contain."""
        return tuple(p for p in self.extra_levels if p.level not in self.abstained)

    @property
    def n_false_positives(self) -> int:
        return len(self.false_positives)

    @property
    def distances_mm(self) -> list[float]:
        """Distances [mm] of the predicted labelled levels."""
        return [s.distance_mm for s in self.levels if s.distance_mm is not None]

    @property
    def mean_distance_mm(self) -> float | None:
        d = self.distances_mm
        return float(np.mean(d)) if d else None

    @property
    def f1(self) -> dict[float, float]:
        """F1@k × 100 per threshold k."""
        return {k: c.f1 for k, c in self.f1_counts.items()}

    def to_dict(self) -> dict[str, Any]:
        return {
            "session": self.session,
            "min_length": self.min_length,
            "n_correct": self.n_correct,
            "n_abstained": self.n_abstained,
            "n_wrong": self.n_wrong,
            "n_missed": self.n_missed,
            "n_false_positives": self.n_false_positives,
            "n_levels": self.n_levels,
            "mean_distance_mm": self.mean_distance_mm,
            "frame_accuracy_pct": self.frame_accuracy,
            "f1": {_k_key(k): v for k, v in self.f1.items()},
            "f1_counts": {_k_key(k): c._asdict() for k, c in self.f1_counts.items()},
            "edit": self.edit,
            "abstained": sorted(self.abstained, key=_level_order),
            "levels": [s.to_dict() for s in self.levels],
            "extra_levels": [
                p.to_dict() | {"abstained": p.level in self.abstained} for p in self.extra_levels
            ],
        }


def _level_order(level: str) -> int:
    return LEVEL_CLASSES.get(level, len(LEVEL_CLASSES) + 1)


def scores_from_dict(doc: dict[str, Any]) -> SessionScores:
    """`SessionScores` back from its `to_dict()` (a cohort's result.json, a study's fusion.json): levels,
    extra levels, abstentions, frame accuracy and edit; not the F1 counts. A missing IoU reads 0, a missing
    run count 0, a missing abstention flag False (documents written before abstention was scored)."""
    levels = []
    for d in doc.get("levels", []):
        predicted = None
        if d.get("predicted_start_mm") is not None and d.get("predicted_end_mm") is not None:
            predicted = (float(d["predicted_start_mm"]), float(d["predicted_end_mm"]))
        abstained = bool(d.get("abstained"))
        levels.append(
            LevelScore(
                str(d["level"]),
                (float(d["labelled_start_mm"]), float(d["labelled_end_mm"])),
                predicted,
                float(d.get("iou") or 0.0),
                bool(d.get("correct")) and not abstained,
                None if d.get("distance_mm") is None else float(d["distance_mm"]),
                int(d.get("n_runs") or 0),
                abstained,
            )
        )
    extra = tuple(
        PredictedLevel(
            str(d["level"]),
            int(d.get("start_sample") or 0),
            int(d.get("end_sample") or 0),
            float(d["start_mm"]),
            float(d["end_mm"]),
            int(d.get("n_runs") or 0),
        )
        for d in doc.get("extra_levels", [])
    )
    declined = {str(v) for v in doc.get("abstained", [])}
    declined |= {lv.level for lv in levels if lv.abstained}
    declined |= {str(d["level"]) for d in doc.get("extra_levels", []) if d.get("abstained")}

    def number(key: str) -> float:
        v = doc.get(key)
        return float("nan") if v is None else float(v)

    return SessionScores(
        levels=tuple(levels),
        extra_levels=extra,
        frame_accuracy=number("frame_accuracy_pct"),
        edit=number("edit"),
        session=str(doc.get("session", "")),
        min_length=int(doc.get("min_length") or 1),
        abstained=frozenset(declined),
    )


def score_session(
    pred_classes: npt.ArrayLike,
    grid_positions_mm: npt.ArrayLike,
    labels: Labels,
    *,
    session: str = "",
    min_length: int = 1,
    overlaps: Sequence[float] = OVERLAPS,
    abstained: Collection[str] = (),
) -> SessionScores:
    """All scores of one session: per level, extra levels, frame accuracy, F1@k and edit (level classes).

    `abstained`: the levels the method abstained on (`ALL_ABSTAINED` when it abstained as a whole); they are
    never correct nor false positives. With `min_length` > 1 the prediction is smoothed once
    (`segments.smooth_classes`) and every score is computed on the smoothed sequence.
    """
    x = as_grid(grid_positions_mm)
    classes = smooth_classes(pred_classes, min_length)
    _check_lengths(classes, x)
    target = labels_to_classes(labels, x)
    return SessionScores(
        levels=tuple(score_levels(classes, x, labels, abstained=abstained)),
        extra_levels=tuple(extra_levels(classes, x, labels)),
        frame_accuracy=frame_accuracy(classes, target),
        f1_counts={k: segment_counts(classes, target, k, LEVEL_BG_CLASSES) for k in overlaps},
        edit=edit_score(classes, target, LEVEL_BG_CLASSES),
        session=session,
        min_length=min_length,
        abstained=frozenset(abstained),
    )


def missed_scores(labels: Labels, session: str = "", *, abstained: bool = False) -> SessionScores:
    """Scores of a method that predicted nothing: every labelled lumbar level missed (it could not run) or,
    with `abstained`, abstained (it abstained as a whole)."""
    return SessionScores(
        levels=tuple(
            LevelScore(level, (start, end), None, 0.0, False, None, 0, abstained)
            for level, start, end in lumbar_extents(labels)
        ),
        session=session,
        abstained=ALL_ABSTAINED if abstained else frozenset(),
    )


def abstained_scores(labels: Labels, session: str = "") -> SessionScores:
    """Scores of a method that abstained as a whole: every labelled lumbar level 'abstained'."""
    return missed_scores(labels, session, abstained=True)


PaperRow = LevelResult
"""One method's row of the paper's Table IV (`spinefuse.paper.LevelResult`)."""
PAPER_TABLE_IV: Mapping[str, PaperRow] = TABLE_IV
"""Tirindelli et al., Table IV: 5 unseen subjects, 20 levels (`spinefuse.paper.TABLE_IV`)."""
DECODED = "decoded"
"""Table IV rows of levels decoded under the anatomical order (`fusion.decode`)."""
RAW = "raw argmax"
"""Table IV rows of the raw per-sample argmax."""


class TableIVRow(NamedTuple):
    """One method over a cohort: correct levels summed over sessions, distances over all predicted levels;
    the labelled levels not correct split into abstained, wrong and missed, and the false positives
    (reported levels that are not labelled)."""

    method: str
    n_sessions: int
    n_correct: int
    n_levels: int
    n_distances: int
    distance_mean_mm: float | None
    distance_std_mm: float | None
    decoding: str = DECODED
    """How the per-sample classes were turned into levels: `DECODED` (anatomical order) or `RAW`."""
    n_abstained: int = 0
    n_wrong: int = 0
    n_missed: int = 0
    n_false_positives: int = 0

    @property
    def paper(self) -> PaperRow | None:
        return PAPER_TABLE_IV.get(self.method.lower())

    @property
    def title(self) -> str:
        """The method's name, marked when it is the raw argmax."""
        name = METHOD_NAMES.get(self.method.lower(), self.method)
        return name if self.decoding == DECODED else f"{name} ({self.decoding})"


TABLE_IV_HEADERS = (
    "Method",
    "Correctly classified (paper)",
    "Correctly classified (ours)",
    "Distance [mm] (paper)",
    "Distance [mm] (ours)",
    "Abstained / wrong / missed (ours)",
    "False positives (ours)",
)
"""Columns of `TableIV.to_table`."""


def _fmt_distance(mean: float | None, std: float | None) -> str:
    if mean is None:
        return "–"
    return f"{mean:.2f} ± {std:.2f}" if std is not None else f"{mean:.2f}"


def _opt(v: float | int | None) -> str:
    return "" if v is None else str(v)


@dataclass(frozen=True)
class TableIV:
    """The paper's Table IV for our sessions; `ddof` is the delta degrees of freedom of the std."""

    rows: tuple[TableIVRow, ...]
    ddof: int = 0

    def to_table(self) -> Table:
        """Paper's numbers beside ours, one row per method ('–' where the paper has no such method)."""
        rows = []
        for r in self.rows:
            p = r.paper
            rows.append(
                (
                    r.title,
                    f"{p.n_correct}/{p.n_levels}" if p else "–",
                    f"{r.n_correct}/{r.n_levels}",
                    _fmt_distance(p.distance_mean_mm, p.distance_std_mm) if p else "–",
                    _fmt_distance(r.distance_mean_mm, r.distance_std_mm),
                    f"{r.n_abstained} / {r.n_wrong} / {r.n_missed}",
                    str(r.n_false_positives),
                )
            )
        return Table(TABLE_IV_HEADERS, tuple(rows))

    def to_markdown(self) -> str:
        """`to_table` as a Markdown pipe table, ending in a newline."""
        return markdown_table(self.to_table()) + "\n"

    def to_csv(self) -> str:
        """One line per method: ours, then the paper's (empty where the paper has no such method)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(
            [
                "method",
                "n_sessions",
                "n_correct",
                "n_levels",
                "n_distances",
                "distance_mean_mm",
                "distance_std_mm",
                "paper_n_correct",
                "paper_n_levels",
                "paper_distance_mean_mm",
                "paper_distance_std_mm",
                "decoding",
                "n_abstained",
                "n_wrong",
                "n_missed",
                "n_false_positives",
            ]
        )
        for r in self.rows:
            p = r.paper
            w.writerow(
                [
                    r.method,
                    r.n_sessions,
                    r.n_correct,
                    r.n_levels,
                    r.n_distances,
                    _opt(r.distance_mean_mm),
                    _opt(r.distance_std_mm),
                    *(("", "", "", "") if p is None else p),
                    r.decoding,
                    r.n_abstained,
                    r.n_wrong,
                    r.n_missed,
                    r.n_false_positives,
                ]
            )
        return buf.getvalue()

    def to_dict(self) -> dict[str, Any]:
        return {
            "ddof": self.ddof,
            "rows": [
                r._asdict() | {"paper": None if r.paper is None else r.paper._asdict()} for r in self.rows
            ],
        }


def table_iv(
    rows: Mapping[str, Sequence[SessionScores]],
    *,
    ddof: int = 0,
    raw: Mapping[str, Sequence[SessionScores]] | None = None,
) -> TableIV:
    """Table IV over a cohort: per method, correct/levels summed over sessions (abstained levels are not
    correct), abstained / wrong / missed / false positives, and the distance mean ± std [mm] over all
    predicted levels (`ddof` 0: numpy's population std; the paper does not say which).

    `rows` are the decoded predictions; `raw` (optional) the same methods' raw per-sample argmax, each
    listed after its decoded row and marked `RAW`. Methods the paper reports (force, US, fusion;
    case-insensitive) come first in its order, others after.
    """
    order = list(PAPER_TABLE_IV)
    raw = raw or {}

    def rank(m: str) -> int:
        return order.index(m.lower()) if m.lower() in order else len(order)

    methods = sorted([*rows, *(m for m in raw if m not in rows)], key=rank)
    out: list[TableIVRow] = []
    for method in methods:
        for decoding, source in ((DECODED, rows), (RAW, raw)):
            if method in source:
                out.append(_table_iv_row(method, source[method], ddof, decoding))
    return TableIV(tuple(out), ddof)


def _table_iv_row(method: str, sessions: Sequence[SessionScores], ddof: int, decoding: str) -> TableIVRow:
    d = [v for s in sessions for v in s.distances_mm]
    mean = float(np.mean(d)) if d else None
    std = float(np.std(d, ddof=ddof)) if len(d) > ddof else None
    return TableIVRow(
        method,
        len(sessions),
        sum(s.n_correct for s in sessions),
        sum(s.n_levels for s in sessions),
        len(d),
        mean,
        std,
        decoding,
        sum(s.n_abstained for s in sessions),
        sum(s.n_wrong for s in sessions),
        sum(s.n_missed for s in sessions),
        sum(s.n_false_positives for s in sessions),
    )

"""Segments of a per-sample class sequence and the MS-TCN segmentation metrics.

A class sequence is one integer class per grid sample. A `Segment` is a run of equal class, in samples:
`start` inclusive, `end` exclusive.

Metrics follow the semantics of the MS-TCN evaluation (yabufarha/ms-tcn, `eval.py`, itself adapted from
colincsl/TemporalConvolutionalNetworks), re-implemented here:

- `frame_accuracy`: percentage [%] of samples whose predicted class equals the true class (all classes,
  background included).
- Segment metrics see only the runs whose class is not in `bg_classes`; the caller names those classes
  explicitly (for level localisation: background and gap, see `spinefuse.evaluate.levels`).
- `edit_score`: (1 − Levenshtein(pred labels, true labels) / max(len)) × 100 over the sequences of segment
  labels. Deviation: when neither sequence has a segment the reference divides 0 by 0; here the score is
  100 (two empty sequences are identical).
- `f1_at_k`: predicted segments are visited in order; each is compared (IoU over samples) with every true
  segment of the same label and the best one is taken (the first on ties). It is a true positive when
  that IoU is **≥** `overlap` (the reference tests `IoU >= overlap`) and that true segment is not yet
  matched; otherwise a false positive. As in the reference, a predicted segment whose best true segment is
  already matched is a false positive even if another true segment would qualify. Unmatched true segments
  are false negatives. F1 = 2PR / (P + R) × 100, and 0 when P + R is 0 or undefined (the reference's
  `nan_to_num`). Over a cohort the reference sums the counts first: use `segment_counts` and `sum_counts`.
"""

from __future__ import annotations

import heapq
from collections.abc import Collection, Iterable, Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from spinefuse.errors import InputError

from ..arrays import Int64Array

OVERLAPS: tuple[float, ...] = (0.10, 0.25, 0.50)
"""The IoU thresholds k of F1@k reported by MS-TCN (and here)."""


class Segment(NamedTuple):
    """A run of one class: samples `start` (inclusive) to `end` (exclusive)."""

    label: int
    start: int
    end: int

    @property
    def length(self) -> int:
        """Number of samples."""
        return self.end - self.start


class SegmentCounts(NamedTuple):
    """True positives, false positives and false negatives of segment matching at one IoU threshold."""

    tp: int
    fp: int
    fn: int

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    @property
    def f1(self) -> float:
        """F1 × 100; 0 when precision + recall is 0."""
        p, r = self.precision, self.recall
        return 200.0 * p * r / (p + r) if p + r > 0 else 0.0


def as_classes(classes: npt.ArrayLike) -> Int64Array:
    """A 1D int64 copy of `classes`; raises ValueError for other shapes or non-integer values."""
    arr = np.asarray(classes)
    if arr.ndim != 1:
        raise InputError(f"a class sequence must be 1D, got shape {arr.shape}")
    if arr.size == 0 or np.issubdtype(arr.dtype, np.integer) or arr.dtype == np.bool_:
        return arr.astype(np.int64)
    if (
        not np.issubdtype(arr.dtype, np.floating)
        or not np.all(np.isfinite(arr))
        or np.any(arr != np.round(arr))
    ):
        raise InputError("a class sequence must hold integer classes")
    return arr.astype(np.int64)


def _runs(classes: Int64Array) -> list[Segment]:
    if classes.size == 0:
        return []
    cuts = np.flatnonzero(classes[1:] != classes[:-1]) + 1
    starts = np.concatenate(([0], cuts))
    ends = np.concatenate((cuts, [classes.size]))
    return [Segment(int(classes[s]), int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


def segments_from_classes(classes: npt.ArrayLike, min_length: int = 1) -> list[Segment]:
    """The runs of equal class in `classes`, in order; runs shorter than `min_length` samples are merged away.

    Merge rule (whatever the classes mean): while more than one run is left and some run is shorter than
    `min_length`, take the shortest such run (the earliest on ties). If its two neighbours have the same
    class, the three become one run of that class; otherwise it joins its longer neighbour (the preceding
    one on ties, or the only one at either end of the sequence). A single remaining run is kept whatever
    its length. `min_length` ≤ 1 keeps every run.
    """
    runs = _runs(as_classes(classes))
    if min_length <= 1 or len(runs) <= 1:
        return runs
    return _merge_short(runs, min_length)


def _merge_short(runs: list[Segment], min_length: int) -> list[Segment]:
    n = len(runs)
    label = [r.label for r in runs]
    start = [r.start for r in runs]
    end = [r.end for r in runs]
    prev = [i - 1 for i in range(n)]
    nxt = [i + 1 if i + 1 < n else -1 for i in range(n)]
    alive = [True] * n
    n_alive = n
    heap = [(end[i] - start[i], start[i], i) for i in range(n) if end[i] - start[i] < min_length]
    heapq.heapify(heap)

    def unlink(i: int) -> None:
        p, q = prev[i], nxt[i]
        if p >= 0:
            nxt[p] = q
        if q >= 0:
            prev[q] = p
        alive[i] = False

    while heap and n_alive > 1:
        length, s, i = heapq.heappop(heap)
        if not alive[i] or length != end[i] - start[i] or s != start[i]:
            continue  # stale entry
        p, q = prev[i], nxt[i]
        if p >= 0 and q >= 0 and label[p] == label[q]:
            end[p] = end[q]
            unlink(i)
            unlink(q)
            n_alive -= 2
            target = p
        elif q < 0 or (p >= 0 and end[p] - start[p] >= end[q] - start[q]):
            end[p] = end[i]
            unlink(i)
            n_alive -= 1
            target = p
        else:
            start[q] = start[i]
            unlink(i)
            n_alive -= 1
            target = q
        if end[target] - start[target] < min_length:
            heapq.heappush(heap, (end[target] - start[target], start[target], target))
    return [Segment(label[i], start[i], end[i]) for i in range(n) if alive[i]]


def segments_to_classes(segments: Iterable[Segment]) -> Int64Array:
    """The class sequence of contiguous `segments` (the inverse of `segments_from_classes`)."""
    segs = list(segments)
    out = np.empty(segs[-1].end if segs else 0, dtype=np.int64)
    pos = 0
    for seg in segs:
        if seg.start != pos or seg.end < seg.start:
            raise InputError(f"segments must be contiguous from sample 0; {seg} follows sample {pos}")
        out[seg.start : seg.end] = seg.label
        pos = seg.end
    return out


def smooth_classes(classes: npt.ArrayLike, min_length: int) -> Int64Array:
    """`classes` with runs shorter than `min_length` samples merged away (rule: `segments_from_classes`)."""
    arr = as_classes(classes)
    if min_length <= 1:
        return arr
    return segments_to_classes(segments_from_classes(arr, min_length))


def _check_pair(pred: npt.ArrayLike, true: npt.ArrayLike) -> tuple[Int64Array, Int64Array]:
    p, t = as_classes(pred), as_classes(true)
    if p.shape != t.shape:
        raise InputError(f"prediction and truth differ in length: {p.size} vs {t.size} samples")
    return p, t


def _foreground(classes: Int64Array, bg_classes: Collection[int]) -> list[Segment]:
    bg = {int(c) for c in bg_classes}
    return [s for s in _runs(classes) if s.label not in bg]


def frame_accuracy(pred: npt.ArrayLike, true: npt.ArrayLike) -> float:
    """Percentage [%] of samples whose predicted class equals the true one."""
    p, t = _check_pair(pred, true)
    if p.size == 0:
        raise InputError("frame accuracy of an empty sequence is undefined")
    return 100.0 * float(np.count_nonzero(p == t)) / p.size


def levenshtein(a: Sequence[int], b: Sequence[int]) -> int:
    """Edit distance (insertions, deletions, substitutions, each costing 1) between two label sequences."""
    row = list(range(len(b) + 1))
    for i, x in enumerate(a, start=1):
        diag, row[0] = row[0], i
        for j, y in enumerate(b, start=1):
            diag, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, diag + (x != y))
    return row[-1]


def edit_score(pred: npt.ArrayLike, true: npt.ArrayLike, bg_classes: Collection[int]) -> float:
    """Segmental edit score × 100 over the non-background segment labels (100 when both have none)."""
    p, t = _check_pair(pred, true)
    a = [s.label for s in _foreground(p, bg_classes)]
    b = [s.label for s in _foreground(t, bg_classes)]
    longest = max(len(a), len(b))
    return 100.0 if longest == 0 else (1.0 - levenshtein(a, b) / longest) * 100.0


def segment_iou(a: Segment, b: Segment) -> float:
    """Intersection over union of two segments' samples (0 when disjoint)."""
    inter = min(a.end, b.end) - max(a.start, b.start)
    if inter <= 0:
        return 0.0
    return inter / (a.length + b.length - inter)


def segment_counts(
    pred: npt.ArrayLike, true: npt.ArrayLike, overlap: float, bg_classes: Collection[int]
) -> SegmentCounts:
    """TP/FP/FN of the non-background segments at IoU threshold `overlap` in (0, 1]; TP at IoU ≥ it."""
    if not 0.0 < overlap <= 1.0:
        raise InputError(f"overlap must lie in (0, 1], got {overlap!r}")
    p, t = _check_pair(pred, true)
    p_segs, t_segs = _foreground(p, bg_classes), _foreground(t, bg_classes)
    hit = [False] * len(t_segs)
    tp = fp = 0
    for ps in p_segs:
        best, best_iou = -1, 0.0
        for j, ts in enumerate(t_segs):
            if ts.label == ps.label:
                iou = segment_iou(ps, ts)
                if best < 0 or iou > best_iou:
                    best, best_iou = j, iou
        if best >= 0 and best_iou >= overlap and not hit[best]:
            hit[best] = True
            tp += 1
        else:
            fp += 1
    return SegmentCounts(tp, fp, len(t_segs) - sum(hit))


def sum_counts(counts: Iterable[SegmentCounts]) -> SegmentCounts:
    """Counts summed over sequences (the reference's cohort F1 is the F1 of these sums)."""
    tp = fp = fn = 0
    for c in counts:
        tp, fp, fn = tp + c.tp, fp + c.fp, fn + c.fn
    return SegmentCounts(tp, fp, fn)


def f1_at_k(pred: npt.ArrayLike, true: npt.ArrayLike, overlap: float, bg_classes: Collection[int]) -> float:
    """Segmental F1@k × 100 of one sequence at IoU threshold `overlap` = k (TP at IoU ≥ k)."""
    return segment_counts(pred, true, overlap, bg_classes).f1

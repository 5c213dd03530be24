"""Labelled frames for the vertebra/gap CNN, drawn from sessions and their level labels.

A frame is a *vertebra* frame when the probe centre lies within a labelled level segment, a *gap* frame
when it lies between two labelled levels; frames over the sacrum (before the first level) or past the last
level are left out, as are frames within `margin_mm` of a segment boundary (ambiguous). Positions come
from the label times when the labels carry them (robot clock, compared with frame receive times), otherwise
from the pose: the frame's position along the scan in mm.

Subjects, not frames, are split: a subject's frames are all in one fold.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, Int64Array
from ..errors import ConfigError
from ..io import Labels, Session, open_session
from ..io.manifest import ManifestSession
from ..models.frames import to_gray
from ..progress import CountProgress

GAP, VERTEBRA = 0, 1


def subject_folds(subjects: Sequence[str], k: int, seed: int) -> list[list[str]]:
    """`k` disjoint groups of subjects of near-equal size (a subject-level k-fold split)."""
    if k < 2:
        raise ConfigError(f"cross-validation needs at least 2 folds, not {k}")
    if len(subjects) < k:
        raise ConfigError(f"{k}-fold cross-validation needs at least {k} subjects, found {len(subjects)}")
    order = [subjects[i] for i in np.random.default_rng(seed).permutation(len(subjects))]
    return [sorted(order[i::k]) for i in range(k)]


def frame_classes(session: Session, labels: Labels, margin_mm: float = 1.0) -> Int64Array:
    """Per frame of `session`: VERTEBRA, GAP, or -1 (left out). See the module docstring."""
    if session.frames is None:
        return np.empty(0, dtype=np.int64)
    t = session.frames.t_ns
    levels = list(labels.levels)
    if not levels:
        return np.full(len(t), -1, dtype=np.int64)
    if all(seg.start_ns is not None and seg.end_ns is not None for seg in levels):
        levels.sort(key=lambda seg: seg.start_ns or 0)
        speed_mm_s = float(session.metadata.get("speed_mm_s", 20.0))
        position = t.astype(np.float64) / 1e9 * speed_mm_s  # ns → mm at the scan speed (for the margin)
        bounds = [
            (float(seg.start_ns or 0) / 1e9 * speed_mm_s, float(seg.end_ns or 0) / 1e9 * speed_mm_s)
            for seg in levels
        ]
    else:
        levels.sort(key=lambda seg: seg.start_mm if seg.start_mm is not None else 0.0)
        from ..signals.grid import fit_spine_axis, position_along_mm

        if session.pose is None:
            raise ConfigError(f"{session.source}: labels in mm need a pose stream to place the frames")
        position = position_along_mm(fit_spine_axis(session.pose), session.pose, t)
        bounds = [
            (float(seg.start_mm), float(seg.end_mm))
            for seg in levels
            if seg.start_mm is not None and seg.end_mm is not None
        ]
    out = np.full(len(t), -1, dtype=np.int64)
    first, last = bounds[0][0], bounds[-1][1]
    out[(position > first) & (position < last)] = GAP
    for start, end in bounds:
        out[(position >= start) & (position <= end)] = VERTEBRA
    edges = np.array([e for b in bounds for e in b])
    near = np.min(np.abs(position[:, None] - edges[None, :]), axis=1) < margin_mm
    out[near] = -1
    return out


@dataclass
class FrameSet:
    """Frames resized to the network input (uint8, N×H×W), their classes and subjects."""

    images: npt.NDArray[np.uint8]
    classes: Int64Array
    subjects: npt.NDArray[np.str_]
    simulated: bool = False
    """True when every session the frames come from says it is simulated."""

    def __len__(self) -> int:
        return len(self.classes)

    def subset(self, mask: BoolArray) -> FrameSet:
        return FrameSet(self.images[mask], self.classes[mask], self.subjects[mask], self.simulated)

    def counts(self) -> dict[str, int]:
        return {"gap": int(np.sum(self.classes == GAP)), "vertebra": int(np.sum(self.classes == VERTEBRA))}


def balanced(frames: FrameSet, seed: int, max_per_class: int | None = None) -> FrameSet:
    """Undersample to the same number of frames per class (at most `max_per_class`)."""
    rng = np.random.default_rng(seed)
    idx = [np.flatnonzero(frames.classes == c) for c in (GAP, VERTEBRA)]
    n = min(len(i) for i in idx)
    if max_per_class is not None:
        n = min(n, max_per_class)
    keep = np.sort(np.concatenate([rng.choice(i, size=n, replace=False) for i in idx]))
    mask = np.zeros(len(frames), dtype=bool)
    mask[keep] = True
    return frames.subset(mask)


def resize_frames(batch: Sequence[npt.NDArray[Any]], input_size: tuple[int, int]) -> npt.NDArray[np.uint8]:
    """Frames as grayscale uint8 at `input_size` (height, width): bilinear with antialiasing, 64 at a time."""
    import torch
    import torch.nn.functional as F  # noqa: N812

    parts = []
    for start in range(0, len(batch), 64):
        gray = [to_gray(b) * np.float32(255.0) for b in batch[start : start + 64]]
        t = torch.from_numpy(np.stack(gray)).float()[:, None]
        resized = F.interpolate(t, size=input_size, mode="bilinear", align_corners=False, antialias=True)
        parts.append(resized[:, 0].round().clamp(0, 255).to(torch.uint8).numpy())
    return np.concatenate(parts) if parts else np.empty((0, *input_size), dtype=np.uint8)


def collect_frames(
    sessions: Sequence[ManifestSession],
    input_size: tuple[int, int],
    classes_of: Callable[[ManifestSession, Session, Labels], Int64Array],
    *,
    needs: str,
    empty: str,
    progress: CountProgress | None = None,
) -> FrameSet:
    """The frames of `sessions` whose class (`classes_of`: one per frame, −1 for a frame not used) is not
    −1, resized to `input_size` (height, width) and kept as uint8. A session without frames or labels
    raises `ConfigError` naming its file and `needs`; none kept at all raises `empty`."""
    images: list[npt.NDArray[np.uint8]] = []
    classes: list[Int64Array] = []
    subjects: list[str] = []
    simulated = True
    for k, entry in enumerate(sessions, start=1):
        session = open_session(entry.path)
        simulated &= bool(session.metadata.get("simulated", False))
        if session.labels is None or session.frames is None:
            raise ConfigError(f"{entry.path}: {needs}")
        cls = classes_of(entry, session, session.labels)
        wanted = np.flatnonzero(cls >= 0)
        batch = [np.asarray(frame.image) for frame in session.frames.iter_indices(wanted.tolist())]
        images.append(resize_frames(batch, input_size))
        classes.append(cls[wanted])
        subjects.extend([entry.subject_id] * len(wanted))
        if progress:
            progress(k, len(sessions))
    if not images or sum(len(c) for c in classes) == 0:
        raise ConfigError(empty)
    return FrameSet(np.concatenate(images), np.concatenate(classes), np.array(subjects), simulated)


def load_frames(
    sessions: Sequence[ManifestSession],
    input_size: tuple[int, int],
    *,
    margin_mm: float = 1.0,
    progress: CountProgress | None = None,
) -> FrameSet:
    """Every labelled frame of `sessions`, resized to `input_size` (height, width) and kept as uint8.

    Frames are not cropped to their image region here although `analyze` crops them before scoring
    (`models.frame_region`): trained on cropped frames, the default recipe's frame CNN scored lower on the
    held-out subjects (accuracy 0.742 against 0.792 with seed 0, 0.718 against 0.763 with seed 1; SIMULATED)
    and lower on the letterboxed `grabber` family (US-only 5 and 2 of 20 levels against 5 and 11)."""
    return collect_frames(
        sessions,
        input_size,
        lambda _entry, session, labels: frame_classes(session, labels, margin_mm),
        needs="training needs frames and level labels",
        empty="no labelled frames in the chosen sessions",
        progress=progress,
    )

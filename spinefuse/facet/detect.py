"""`detect_facets`: one paramedian-sagittal sweep → facet probability per frame → left and right facet planes.

The facet application of the paper: a facet classifier (`spinefuse train facet`, sidecar kind
'facet-classifier', classes ['non-facet', 'facet']) scores every frame; the two most probable frames at least
`min_separation_mm` apart are the facet planes (`spinefuse.facet.evaluate`, which also states the side
convention). Each plane is given as a position along the sweep [mm from the first pose sample, the label
coordinate] and as the probe position in the robot base frame [m] at that frame: the robot's target.
With facet labels, each side's error [mm] is given too. Nothing here writes files.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..checks import check_option
from ..config import Config
from ..errors import ConfigError, SignalError
from ..io import Labels, OpenOptions, Session, open_session
from ..models.frame_model import FrameModel
from ..models.loading import load_frame_model
from ..models.scoring import FrameScores, score_frames
from ..models.scoring_config import ScoringConfig
from ..progress import CountProgress
from ..signals.grid import fit_spine_axis, position_along_mm
from .evaluate import (
    CLINICAL_THRESHOLD_MM,
    DEFAULT_MIN_SEPARATION_MM,
    SIDES,
    DetectedPlane,
    detect_facet_planes,
    facet_errors,
    first_side_of,
)

FACET = "facet"
"""The positive class of the facet classifier."""


@dataclass(frozen=True)
class FacetPlaneResult(Config):
    """One detected plane: side, position along the sweep [mm], facet probability, the frame's time [ns]
    and where the probe was in the robot base frame [m]; with labels, the labelled position and the error.
    Its record: every field (tuples as lists) and `within_threshold`."""

    DICT_EXTRA: ClassVar[tuple[str, ...]] = ("within_threshold",)
    DICT_LISTS: ClassVar[bool] = True

    side: str
    position_mm: float
    probability: float
    t_ns: int
    base_position_m: tuple[float, float, float] | None
    labelled_mm: float | None = None
    error_mm: float | None = None

    @property
    def within_threshold(self) -> bool | None:
        """Whether the error is below the clinical threshold; None without labels."""
        return None if self.error_mm is None else self.error_mm < CLINICAL_THRESHOLD_MM


@dataclass(frozen=True, eq=False)
class FacetResult:
    """Everything `detect_facets` found on one sweep."""

    source: Path
    session_id: str
    level: str | None
    simulated: bool
    first_side: str
    min_separation_mm: float
    t_ns: Int64Array
    """Times [ns] of the scored frames."""
    positions_mm: FloatArray
    """Position along the sweep [mm] of each scored frame (NaN outside the pose's span)."""
    base_positions_m: FloatArray
    """Probe position in the robot base frame [m] at each scored frame (n×3)."""
    probability: FloatArray
    """Facet probability of each scored frame."""
    planes: dict[str, FacetPlaneResult]
    model: dict[str, Any] = field(default_factory=dict)
    scoring: dict[str, Any] = field(default_factory=dict)

    @property
    def errors_mm(self) -> dict[str, float]:
        """Per labelled side: |detected − labelled| [mm]."""
        return {s: p.error_mm for s, p in self.planes.items() if p.error_mm is not None}

    def to_dict(self, *, frames: bool = True) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "source": str(self.source),
            "session_id": self.session_id,
            "level": self.level,
            "simulated": self.simulated,
            "first_side": self.first_side,
            "min_separation_mm": self.min_separation_mm,
            "threshold_mm": CLINICAL_THRESHOLD_MM,
            "planes": {s: self.planes[s].to_dict() for s in SIDES if s in self.planes},
            "errors_mm": self.errors_mm,
            "model": self.model,
            "scoring": self.scoring,
        }
        if frames:
            doc["frames"] = {
                "t_ns": self.t_ns.tolist(),
                "positions_mm": [None if not np.isfinite(v) else float(v) for v in self.positions_mm],
                "probability": self.probability.tolist(),
            }
        return doc


def frame_positions(session: Session, t_ns: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Position along the sweep [mm] (`spinefuse.signals.grid`) and probe position in the base frame [m]
    (n×3, linear in time; NaN outside the pose's span, like the positions) at times `t_ns`."""
    pose = session.pose
    if pose is None:
        raise SignalError(f"{session.source}: no probe pose; the sweep positions need it")
    axis = fit_spine_axis(pose)
    t = np.asarray(t_ns, dtype=np.int64)
    along = position_along_mm(axis, pose, t)
    ok = np.all(np.isfinite(pose.position_m), axis=1)
    ref = pose.t_ns[ok][0]
    x = (t - ref).astype(np.float64)
    xp = (pose.t_ns[ok] - ref).astype(np.float64)
    base = np.stack([np.interp(x, xp, pose.position_m[ok, k]) for k in range(3)], axis=1)
    base[~np.isfinite(along)] = np.nan
    return along, base


def labelled_facets(session: Session, labels: Labels | None, level: str | None = None) -> dict[str, float]:
    """{side: position along the sweep [mm]} of the labelled facet planes (of `level`, when given): the
    label's `position_mm`, or where the probe was at its `t_ns`. A side given twice raises `ConfigError`."""
    out: dict[str, float] = {}
    if labels is None:
        return out
    for plane in labels.facets:
        if level is not None and plane.level != level:
            continue
        if plane.side in out:
            raise ConfigError(
                f"{session.source}: the labels give the {plane.side} facet plane twice (levels "
                f"{', '.join(sorted({f.level for f in labels.facets}))}); one sweep covers one level"
            )
        if plane.position_mm is not None:
            out[plane.side] = float(plane.position_mm)
        elif plane.t_ns is not None:
            position = float(frame_positions(session, [plane.t_ns])[0][0])
            if np.isfinite(position):
                out[plane.side] = position
    return out


def _level(session: Session) -> str | None:
    levels = {f.level for f in session.labels.facets} if session.labels else set()
    if len(levels) == 1:
        return next(iter(levels))
    sweep = session.metadata.get("sweep_id")
    return str(sweep) if sweep is not None else None


def detect_facets(
    sweep_path: str | Path | Session,
    model_path: str | Path | FrameModel,
    *,
    min_separation_mm: float = DEFAULT_MIN_SEPARATION_MM,
    scoring: ScoringConfig | None = None,
    first_side: str | None = None,
    open_options: OpenOptions | None = None,
    progress: CountProgress | None = None,
) -> FacetResult:
    """The left and right facet planes of one paramedian-sagittal sweep.

    `model_path`: a facet-classifier checkpoint (.safetensors or its sidecar) or a loaded `FrameModel`
    (scored for its 'facet' class). `scoring` defaults to every frame (stride 1: a sweep is ~15 s).
    `first_side`: the side crossed first; default from the metadata's `sweep_first_side`, else its
    `scan_direction` (`spinefuse.facet.evaluate.first_side_of`). Raises `SpinefuseError` subclasses:
    unreadable recording or checkpoint, a model without a 'facet' class, a sweep without frames or pose, an
    unknown `first_side` (checked before anything is read).
    """
    if first_side is not None:
        check_option("first side", first_side, SIDES)
    session = sweep_path if isinstance(sweep_path, Session) else open_session(sweep_path, open_options)
    if isinstance(model_path, FrameModel):
        model = model_path
        if FACET not in model.classes:
            raise ConfigError(f"the model's classes {list(model.classes)} have no {FACET!r} class")
        if model.positive_class != FACET:
            from dataclasses import replace

            model = replace(model, positive_class=FACET, _prepared={})
    else:
        model = load_frame_model(model_path, positive_class=FACET)
    if session.frames is None or len(session.frames) == 0:
        raise SignalError(f"{session.source}: no ultrasound frames to score")
    config = scoring or ScoringConfig(stride=1)
    scores = score_frames(model, session.frames, config, progress=progress)
    return locate_facets(session, scores, min_separation_mm=min_separation_mm, first_side=first_side)


def locate_facets(
    session: Session,
    scores: FrameScores,
    *,
    min_separation_mm: float = DEFAULT_MIN_SEPARATION_MM,
    first_side: str | None = None,
) -> FacetResult:
    """The left and right facet planes of `session` from facet probabilities already scored on its frames
    (`scores`, e.g. from `score_frames` or an `IncrementalScorer`): the second half of `detect_facets`.

    `first_side`: the side crossed first; default from the metadata (`evaluate.first_side_of`).
    Raises `SignalError` without a pose or when no two scored frames lie `min_separation_mm` apart.
    """
    positions, base = frame_positions(session, scores.t_ns)
    try:
        side = first_side or first_side_of(session.metadata)
    except ConfigError as exc:
        raise ConfigError(f"{session.source}: {exc}") from None
    planes = detect_facet_planes(positions, scores.probability, min_separation_mm, first_side=side)
    level = _level(session)
    truth = labelled_facets(session, session.labels, level)
    errors = facet_errors(planes, truth)
    results: dict[str, FacetPlaneResult] = {}
    for name, plane in planes.items():
        results[name] = _plane_result(plane, scores.t_ns, base, truth.get(name), errors.get(name))
    return FacetResult(
        source=Path(session.source),
        session_id=str(session.metadata.get("session_id") or Path(session.source).stem),
        level=level,
        simulated=bool(session.metadata.get("simulated", False)),
        first_side=side,
        min_separation_mm=float(min_separation_mm),
        t_ns=scores.t_ns,
        positions_mm=positions,
        base_positions_m=base,
        probability=scores.probability,
        planes=results,
        model=scores.model,
        scoring=scores.config,
    )


def _plane_result(
    plane: DetectedPlane, t_ns: Int64Array, base: FloatArray, labelled: float | None, error: float | None
) -> FacetPlaneResult:
    xyz = base[plane.index]
    where = (float(xyz[0]), float(xyz[1]), float(xyz[2])) if np.all(np.isfinite(xyz)) else None
    return FacetPlaneResult(
        plane.side, plane.position_mm, plane.probability, int(t_ns[plane.index]), where, labelled, error
    )

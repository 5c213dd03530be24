"""What the labelling page edits: one recording's frames and signals along the scan and its level extents.

`open_workspace` reads the recording, makes the force (and, with the bundle's frame CNN or a recorded
probability stream, the ultrasound) signal on the scan's grid, places every frame along the scan [mm], and
picks the extents to start from, in this order: a draft left by an interrupted edit, the labels file, the
labels carried in the recording (its labels attachment or sidecar), the model bundle's prediction (the
most trusted method that ran, as `analyze` gives it), nothing. `label_bundle` picks the bundle as
`analyze` does (`fusion.bundle.find_bundle`: --models, $SPINEFUSE_MODELS, the user cache, the shipped one).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..arrays import FloatArray, Int64Array
from ..errors import ConfigError, SchemaError
from ..io import OpenOptions, Session, open_session
from ..io.fingerprint import input_sha256
from ..io.session import Labels
from ..signals.grid import position_along_mm
from ..signals.session import session_signals
from .document import (
    Extent,
    check_extents,
    extents_from_frames,
    extents_of,
    frame_csv,
    labels_document,
    labels_path,
    read_frame_csv,
    read_labels,
    save_labels,
)

if TYPE_CHECKING:
    from ..fusion.bundle import ModelBundle


def draft_path(labels_file: Path) -> Path:
    """Where unsaved edits are kept between saves (`<name>.labels.draft.json`)."""
    return labels_file.with_name(labels_file.name.replace(".labels.json", ".labels.draft.json"))


@dataclass
class LabelWorkspace:
    """One recording prepared for labelling. Positions along the scan [mm], times in ns."""

    recording: Path
    sha256: str
    session: Session
    labels_file: Path
    frame_t_ns: Int64Array
    frame_positions_mm: FloatArray
    grid_mm: FloatArray
    force: FloatArray | None
    us: FloatArray | None
    initial: list[Extent]
    initial_source: str
    prediction: list[Extent] | None = None
    carried: list[Extent] | None = None
    """The mm extents of the labels the recording carries (None: it carries none)."""
    notes: list[str] = field(default_factory=list)

    def current(self) -> tuple[list[Extent], str]:
        """The extents to show now (draft, else labels file, else the recording's labels, else prediction)
        and where they come from."""
        return _initial(self.labels_file, self.sha256, self.carried, self.prediction, [])

    @property
    def draft_file(self) -> Path:
        return draft_path(self.labels_file)

    def page_data(self) -> dict[str, Any]:
        """Everything the page draws, as plain JSON (NaN as null)."""

        def clean(values: FloatArray | None) -> list[float | None] | None:
            if values is None:
                return None
            return [float(v) if np.isfinite(v) else None for v in values]

        levels, source = self.current()
        return {
            "recording": self.recording.name,
            "sha256": self.sha256,
            "labels_file": str(self.labels_file),
            "frames": {
                "count": len(self.frame_t_ns),
                "t_ns": self.frame_t_ns.tolist(),
                "position_mm": clean(self.frame_positions_mm),
            },
            "grid_mm": clean(self.grid_mm),
            "force": clean(self.force),
            "us": clean(self.us),
            "levels": [e.__dict__ for e in levels],
            "initial_source": source,
            "notes": self.notes,
        }


def _initial(
    labels_file: Path,
    sha: str,
    carried: list[Extent] | None,
    prediction: list[Extent] | None,
    notes: list[str],
) -> tuple[list[Extent], str]:
    draft = draft_path(labels_file)
    if draft.is_file():
        try:
            doc = json.loads(draft.read_text(encoding="utf-8"))
            if doc.get("recording_sha256") == sha:
                notes.append(f"unsaved edits restored from {draft.name}")
                return [Extent(**e) for e in doc["levels"]], "draft"
            notes.append(f"{draft.name} was made on another recording and is ignored")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            notes.append(f"{draft.name} cannot be read ({exc}) and is ignored")
    if labels_file.is_file():
        return extents_of(read_labels(labels_file, sha)), "labels file"
    if carried:
        return carried, "recording"
    if prediction:
        return prediction, "model prediction"
    return [], "none"


def label_bundle(models: str | Path | None = None) -> tuple[ModelBundle | None, str | None]:
    """The bundle `analyze` would use (`find_bundle(models)`) and None, or None and why there is none.
    A bundle that is found but cannot be loaded raises, as in `analyze`."""
    from ..fusion.bundle import find_bundle, load_bundle

    try:
        choice = find_bundle(models)
    except ConfigError as exc:  # only without `models`: no bundle anywhere
        return None, f"no model prediction and no ultrasound trace from frames: {exc}"
    return load_bundle(choice.path, source=choice.source), None


def _carried(session: Session, target: Path, notes: list[str]) -> list[Extent] | None:
    """The mm extents of the labels `session` carries, unless they came from `target` itself (the labels
    file comes first anyway); None, with a note, when they are unusable."""
    labels: Labels | None = session.labels
    if labels is None or not labels.levels or Path(labels.source).resolve() == target.resolve():
        return None
    source = labels.source or str(session.source)
    extents = [
        Extent(s.level, float(s.start_mm), float(s.end_mm))
        for s in labels.levels
        if s.start_mm is not None and s.end_mm is not None
    ]
    try:
        extents = check_extents(extents, source)
    except SchemaError as exc:
        notes.append(f"the labels in the recording are not used: {exc}")
        return None
    if not extents:
        notes.append(f"the labels in the recording ({source}) give no level in mm; not used")
        return None
    return extents


def open_workspace(
    recording: str | Path,
    options: OpenOptions | None = None,
    *,
    bundle: ModelBundle | None = None,
    labels_file: Path | None = None,
    fmt: str | None = None,
) -> LabelWorkspace:
    """Prepare `recording` for labelling (the module docstring gives where the levels start from). The
    bundle's frame CNN, when it has one, scores the frames for the ultrasound trace; its localisers run
    only when there is nothing else to start from. Raises `SpinefuseError` for an unreadable recording, a
    session without probe pose, or a labels file that is invalid or was made on another recording."""
    recording = Path(recording)
    session = open_session(recording, options, fmt=fmt)
    sha = input_sha256(recording)
    target = labels_file or labels_path(recording)
    notes: list[str] = []
    carried = _carried(session, target, notes)
    prediction: list[Extent] | None = None
    if bundle is not None and not (target.is_file() or draft_path(target).is_file() or carried):
        from ..analyze import analyze_session
        from ..results import by_trust

        analysis = analyze_session(recording, bundle, open_options=options, fmt=fmt)
        signals = analysis.signals
        trusted = by_trust(analysis.methods)
        if trusted:
            prediction = [Extent(lv.level, lv.start_mm, lv.end_mm) for lv in trusted[0].levels]
            notes.append(f"levels start from the {trusted[0].name} prediction of the model bundle")
    elif bundle is not None:
        signals = session_signals(session, bundle.frame_model, bundle.settings)
    else:
        signals = session_signals(session, None)
    frames = session.frames
    t_ns = np.asarray(frames.t_ns, dtype=np.int64) if frames is not None else np.zeros(0, dtype=np.int64)
    if session.pose is None:  # session_signals has refused already; kept for the type checker
        raise SchemaError(recording, ["no probe pose"])
    positions = position_along_mm(signals.axis, session.pose, t_ns) if len(t_ns) else np.zeros(0)
    initial, source = _initial(target, sha, carried, prediction, notes)
    if source == "recording" and session.labels is not None:
        notes.append(f"levels start from the labels in the recording ({session.labels.source})")
    return LabelWorkspace(
        recording=recording,
        sha256=sha,
        session=session,
        labels_file=target,
        frame_t_ns=t_ns,
        frame_positions_mm=np.asarray(positions, dtype=np.float64),
        grid_mm=signals.grid.positions_mm,
        force=signals.force.values if signals.force is not None else None,
        us=signals.us.values if signals.us is not None else None,
        initial=initial,
        initial_source=source,
        prediction=prediction,
        carried=carried,
        notes=notes,
    )


def import_frame_labels(
    workspace: LabelWorkspace, csv_path: Path, annotator: str = ""
) -> tuple[int, Path | None]:
    """Save the levels of a per-frame CSV as the workspace's labels; returns (levels, backup or None)."""
    classes = read_frame_csv(csv_path, workspace.frame_t_ns)
    extents = extents_from_frames(classes, workspace.frame_positions_mm, str(csv_path))
    backup = save_labels(
        workspace.labels_file, labels_document(extents, workspace.sha256, annotator=annotator)
    )
    return len(extents), backup


def saved_labels(workspace: LabelWorkspace) -> dict[str, Any]:
    """The workspace's saved labels document; `ConfigError` when there is none yet."""
    if not workspace.labels_file.is_file():
        raise ConfigError(f"{workspace.labels_file}: no saved labels yet")
    return read_labels(workspace.labels_file, workspace.sha256)


def export_frame_labels(workspace: LabelWorkspace, out: Path) -> int:
    """Write the saved labels as a per-frame CSV at `out`; returns the number of frames."""
    text = frame_csv(extents_of(saved_labels(workspace)), workspace.frame_t_ns, workspace.frame_positions_mm)
    out.write_text(text, encoding="utf-8")
    return len(workspace.frame_t_ns)

"""Level labels made by a person: checks, the sidecar file with its recording hash, per-frame CSV.

A label document follows data_schema/labels.schema.json and carries `recording_sha256`, the SHA-256 of
the recording it was made on (`spinefuse.io.fingerprint.input_sha256`), so labels are never applied to
another recording by mistake. Saving is atomic: the new document is written to a temporary file and
renamed over the old one, which is first kept as `<name>.labels.json.bak`.

Per-frame CSV (what annotators of the paper's kind produce): a header row, then one row per frame with
`frame` (index from 0) or `t_ns` (session time base), and `class` (background, S1, L5 … L1, gap).
Consecutive frames of one level become that level's extent; its ends are the positions along the scan of
its first and last frame [mm].
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import Int64Array
from ..errors import SchemaError
from ..io.sidecar import sidecar_path
from ..schema import validate_document

LUMBAR_ORDER: tuple[str, ...] = ("S1", "L5", "L4", "L3", "L2", "L1", "T12")
"""Caudal to cranial: the order in which the probe meets the levels."""
NOT_A_LEVEL = ("background", "gap", "")
BACKUP_SUFFIX = ".bak"


@dataclass(frozen=True)
class Extent:
    """One labelled level along the scan [mm from the first pose sample]."""

    level: str
    start_mm: float
    end_mm: float


def check_extents(extents: Sequence[Extent], source: str) -> list[Extent]:
    """`extents` sorted along the scan; `SchemaError` naming `source` for an unknown, repeated, empty,
    out-of-order or overlapping level."""
    problems: list[str] = []
    for e in extents:
        if e.level not in LUMBAR_ORDER:
            problems.append(f"unknown level {e.level!r} (one of {', '.join(LUMBAR_ORDER)})")
        if not (np.isfinite(e.start_mm) and np.isfinite(e.end_mm)) or e.end_mm <= e.start_mm:
            problems.append(f"{e.level}: end {e.end_mm} mm must be after start {e.start_mm} mm")
    names = [e.level for e in extents]
    for name in sorted({n for n in names if names.count(n) > 1}):
        problems.append(f"{name} is labelled {names.count(name)} times (each level at most once)")
    if problems:
        raise SchemaError(source, problems)
    ordered = sorted(extents, key=lambda e: e.start_mm)
    for a, b in itertools.pairwise(ordered):
        if b.start_mm < a.end_mm:
            problems.append(
                f"{a.level} ({a.start_mm:.1f}–{a.end_mm:.1f} mm) overlaps {b.level} "
                f"({b.start_mm:.1f}–{b.end_mm:.1f} mm)"
            )
        if LUMBAR_ORDER.index(b.level) < LUMBAR_ORDER.index(a.level):
            problems.append(
                f"{b.level} comes after {a.level} along the scan, but the probe meets "
                f"{b.level} first (caudal to cranial: {', '.join(LUMBAR_ORDER)})"
            )
    if problems:
        raise SchemaError(source, problems)
    return ordered


def labels_document(
    extents: Sequence[Extent], recording_sha256: str, *, annotator: str = "", notes: str = ""
) -> dict[str, Any]:
    """A labels document (schema version 1) for the checked `extents`."""
    ordered = check_extents(extents, "labels")
    doc: dict[str, Any] = {
        "schema_version": 1,
        "coordinate": {"axis": "scan arc length from the first pose sample"},
        "recording_sha256": recording_sha256,
        "levels": [
            {"level": e.level, "start_mm": _down(e.start_mm), "end_mm": _up(e.end_mm)} for e in ordered
        ],
    }
    if annotator:
        doc["annotator"] = annotator
    if notes:
        doc["notes"] = notes
    return doc


def _down(mm: float) -> float:
    """`mm` to a micrometre, rounded outwards so that a rounded extent still holds its frames."""
    return math.floor(mm * 1000.0 + 1e-6) / 1000.0


def _up(mm: float) -> float:
    return math.ceil(mm * 1000.0 - 1e-6) / 1000.0


def extents_of(doc: dict[str, Any]) -> list[Extent]:
    """The mm extents of a labels document (levels given only in time are left out)."""
    return [
        Extent(str(s["level"]), float(s["start_mm"]), float(s["end_mm"]))
        for s in doc.get("levels", [])
        if "start_mm" in s and "end_mm" in s
    ]


def read_labels(path: Path, recording_sha256: str | None) -> dict[str, Any]:
    """Parse and validate the labels at `path`; `SchemaError` when invalid or made on another recording
    (its `recording_sha256` differs from the given one)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SchemaError(path, [f"cannot read labels as JSON: {exc}"]) from exc
    problems = validate_document(doc, "labels")
    if problems:
        raise SchemaError(path, problems)
    made_on = doc.get("recording_sha256")
    if recording_sha256 is not None and made_on is not None and made_on != recording_sha256:
        raise SchemaError(
            path,
            [
                f"these labels were made on another recording (SHA-256 {made_on[:12]}…, this one is "
                f"{recording_sha256[:12]}…); move or rename the file to start afresh"
            ],
        )
    check_extents(extents_of(doc), str(path))
    return dict(doc)


def save_labels(path: Path, doc: dict[str, Any]) -> Path | None:
    """Write `doc` to `path` atomically, keeping the previous file as `<path>.bak`; returns the backup."""
    problems = validate_document(doc, "labels")
    if problems:
        raise SchemaError(path, problems)
    check_extents(extents_of(doc), str(path))
    tmp = path.with_name(f".{path.name}.partial")
    data = (json.dumps(doc, indent=2) + "\n").encode()
    backup = path.with_name(path.name + BACKUP_SUFFIX) if path.exists() else None
    try:
        with tmp.open("wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if backup is not None:
            backup.unlink(missing_ok=True)
            os.link(path, backup)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return backup


def labels_path(recording: Path) -> Path:
    """The labels sidecar of `recording` (data_schema: `<name>.labels.json`, bag folders inside)."""
    return sidecar_path(recording, "labels")


def extents_from_frames(
    classes: Sequence[str], frame_positions_mm: npt.ArrayLike, source: str
) -> list[Extent]:
    """Level extents from one class name per frame; a level that appears in two separate runs is refused."""
    pos = np.asarray(frame_positions_mm, dtype=np.float64)
    if len(classes) != len(pos):
        raise SchemaError(source, [f"{len(classes)} classes for {len(pos)} frames"])
    runs: list[tuple[str, int, int]] = []
    for i, name in enumerate(classes):
        if runs and runs[-1][0] == name and runs[-1][2] == i - 1:
            runs[-1] = (name, runs[-1][1], i)
        else:
            runs.append((name, i, i))
    extents = []
    for name, first, last in runs:
        if name in NOT_A_LEVEL:
            continue
        lo, hi = float(np.nanmin(pos[first : last + 1])), float(np.nanmax(pos[first : last + 1]))
        extents.append(Extent(name, lo, hi if hi > lo else lo + 1e-3))
    return check_extents(extents, source)


def read_frame_csv(path: Path, frame_t_ns: Int64Array) -> list[str]:
    """One class name per frame from a per-frame CSV (`frame` or `t_ns` column, and `class`); frames the
    file does not list are background."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SchemaError(path, [f"cannot read the CSV: {exc}"]) from exc
    rows = list(csv.DictReader(io.StringIO(text)))
    fields = set(rows[0]) if rows else set()
    key = "frame" if "frame" in fields else "t_ns" if "t_ns" in fields else None
    if key is None or "class" not in fields:
        raise SchemaError(path, ["a per-frame CSV needs a 'frame' or 't_ns' column and a 'class' column"])
    out = ["background"] * len(frame_t_ns)
    allowed = set(LUMBAR_ORDER) | {"background", "gap"}
    for line, row in enumerate(rows, start=2):
        name = (row["class"] or "").strip()
        if name not in allowed:
            raise SchemaError(
                path, [f"line {line}: unknown class {name!r} (one of {', '.join(sorted(allowed))})"]
            )
        try:
            value = int(row[key])
        except (TypeError, ValueError):
            raise SchemaError(path, [f"line {line}: {key} {row[key]!r} is not an integer"]) from None
        if key == "frame":
            index = value
        else:
            index = int(np.searchsorted(frame_t_ns, value))
            if index >= len(frame_t_ns) or frame_t_ns[index] != value:
                raise SchemaError(path, [f"line {line}: no frame at t_ns {value}"])
        if not 0 <= index < len(out):
            raise SchemaError(path, [f"line {line}: frame {index} outside 0…{len(out) - 1}"])
        out[index] = name
    return out


def frame_csv(extents: Sequence[Extent], frame_t_ns: Int64Array, frame_positions_mm: npt.ArrayLike) -> str:
    """The per-frame CSV (`frame,t_ns,class`) of `extents`: each frame's class is the level whose extent
    holds the frame's position along the scan, else 'gap' between two levels, else 'background'."""
    pos = np.asarray(frame_positions_mm, dtype=np.float64)
    ordered = sorted(extents, key=lambda e: e.start_mm)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["frame", "t_ns", "class"])
    for i, (t, s) in enumerate(zip(frame_t_ns.tolist(), pos.tolist(), strict=True)):
        name = "background"
        if ordered and np.isfinite(s):
            inside = [e.level for e in ordered if e.start_mm <= s <= e.end_mm]
            if inside:
                name = inside[0]
            elif ordered[0].start_mm < s < ordered[-1].end_mm:
                name = "gap"
        writer.writerow([i, t, name])
    return buffer.getvalue()


def write_labelled_copy(recording: Path, doc: dict[str, Any], out: Path) -> Path:
    """A copy of the MCAP `recording` at `out` with `doc` as its labels attachment (any old one replaced);
    every other record is copied unchanged. Written to a temporary name and renamed when complete."""
    from ..errors import ConfigError
    from ..io.copy import copy_records, copy_writer, input_kind
    from ..io.mcap import LABELS_ATTACHMENT

    if input_kind(recording) != "mcap":
        raise ConfigError(
            f"{recording}: labels go into a copy of an MCAP only; this recording keeps a sidecar"
        )
    if out.resolve() == recording.resolve():
        raise ConfigError(f"{out}: the labelled copy must not overwrite the recording")
    problems = validate_document(doc, "labels")
    if problems:
        raise SchemaError(out, problems)
    with copy_writer(recording, out) as writer:
        copy_records(recording, writer, skip_attachments={LABELS_ATTACHMENT})
        writer.add_attachment(0, 0, LABELS_ATTACHMENT, "application/json", json.dumps(doc).encode())
    return out

"""The report as data: `report.json` (everything an analysis found, JSON-ready) and `levels.csv` (one row
per method × level).

NaN and infinities become null (`json_ready`), so `json.dumps(..., allow_nan=False)` accepts the document.
Positions are along the scan [mm] (from the first probe pose), robot base positions in metres as analysed.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..evaluate.levels import LevelScore
from ..fusion.sequence import CHANNEL_NAMES, CHANNELS
from ..levels.scheme import CLASS_NAMES, LEVELS

if TYPE_CHECKING:
    from ..results import Analysis, LevelResult, MethodResult

REPORT_VERSION = 1
LEVELS_COLUMNS: tuple[str, ...] = (
    "method",
    "level",
    "start_mm",
    "end_mm",
    "centre_mm",
    "confidence",
    "n_runs",
    "abstained",
    "base_x_m",
    "base_y_m",
    "base_z_m",
    "relied_on_force",
    "relied_on_us",
    "relied_on_either",
    "labelled",
    "labelled_start_mm",
    "labelled_end_mm",
    "iou",
    "correct",
    "outcome",
    "distance_mm",
)
"""Columns of levels.csv. Predicted columns are empty for a labelled level the method did not predict;
label columns (`labelled` … `distance_mm`) are empty when the session has no labels, and all but
`labelled` (false) for a predicted level that is not labelled. `abstained`: the level's confidence is
below the threshold (reported, not counted as found). `outcome` (with labels): `correct`, `abstained`,
`wrong` (reported, IoU ≤ 0.5) or `missed` for a labelled level, `false_positive` for a reported level that
is not labelled (`abstained` when it was abstained); `correct` is false for an abstained level whatever
its IoU (`evaluate.levels`). `relied_on_*`: share [0, 1] of the level's
predicted run where the fusion prediction relied on force / US / either (empty for single inputs)."""


def json_ready(value: Any) -> Any:
    """`value` with numpy arrays and scalars as lists and numbers, tuples as lists, paths as strings and
    NaN / ±inf as None, so that it dumps as strict JSON."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, int):
        return value
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":  # vectorised: the signals hold thousands of values
            finite = np.isfinite(value)
            if finite.all():
                return value.tolist()
            cells = value.astype(object)
            cells[~finite] = None
            return cells.tolist()
        if value.dtype.kind in "biu":
            return value.tolist()
        return json_ready(value.tolist())
    if isinstance(value, np.generic):
        return json_ready(value.item())
    if isinstance(value, Path):
        return str(value)
    return str(value)


def session_name(analysis: Analysis) -> str:
    """The session's id from its metadata, else the recording's name."""
    meta = analysis.session.get("metadata") or {}
    return str(meta.get("session_id") or analysis.source.stem or analysis.source)


def _signals(analysis: Analysis) -> dict[str, Any]:
    sig = analysis.signals
    force = sig.force
    us = sig.us
    return {
        "grid": sig.grid.to_dict(),
        "positions_mm": sig.grid.positions_mm,
        "axis": sig.axis.to_dict(),
        "settings": sig.settings.to_dict(),
        "missing": dict(sig.missing),
        "timings_s": dict(sig.timings_s),
        "force": None
        if force is None
        else {
            "values": force.values,
            "filtered_n": force.filtered_n,
            "raw_n": force.raw_n,
            "valid": force.valid,
            "config": force.config,
            "description": force.description,
            "bridged_fraction": force.bridged_fraction,
            "warnings": list(force.warnings),
        },
        "us": None
        if us is None
        else {
            "values": us.values,
            "raw": us.raw,
            "valid": us.valid,
            "config": us.config,
            "source": us.source,
            "bridged_fraction": us.bridged_fraction,
            "warnings": list(us.warnings),
        },
    }


def _method(method: MethodResult) -> dict[str, Any]:
    loc = method.localisation
    return {
        "variant": method.variant,
        "name": method.name,
        "inputs": [CHANNEL_NAMES[c] for c in CHANNELS[method.variant]],
        "ran": method.ran,
        "reason": method.reason,
        "abstained": method.abstained,
        "inputs_removed": list(method.inputs_removed),
        "fallback": method.fallback,
        "design": method.design,
        "on_agreement": method.on_agreement,
        "levels": [level.to_dict() for level in method.levels],
        "classes": None if loc is None else loc.classes,
        "raw_classes": None if loc is None else loc.raw_classes,
        "decoded": None if loc is None else loc.constrained,
        "temperature": None if loc is None else loc.temperature,
        "raw_runs": None if loc is None else {name: run.to_dict() for name, run in loc.raw_runs.items()},
        "raw_scores": None if method.raw_scores is None else method.raw_scores.to_dict(),
        "probabilities": None if loc is None else loc.probabilities,
        "runs": None if loc is None else {name: run.to_dict() for name, run in loc.runs.items()},
        "relied_on": None if loc is None else loc.trusted(),
        "reliance_drop": None if loc is None else loc.reliance,
        "scores": None if method.scores is None else method.scores.to_dict(),
    }


def _signal_check(analysis: Analysis) -> dict[str, Any]:
    """The vertebral-pattern check of each signal and the recording's figures against the trained ranges."""
    ranges = analysis.trained_ranges
    return {
        "signal_check": {
            "config": analysis.options.get("signal_check"),
            "signals": {m: q.to_dict() for m, q in analysis.signal_quality.items()},
            "agreement": None if analysis.signal_agreement is None else analysis.signal_agreement.to_dict(),
        },
        "scan_ranges": {
            "measured": None if analysis.scan is None else analysis.scan.to_dict(),
            "trained": None if ranges is None else ranges.to_dict(),
            "tolerance": (analysis.options.get("ranges") or {}).get("tolerance"),
        },
    }


def report_dict(analysis: Analysis) -> dict[str, Any]:
    """Everything `analysis` holds, JSON-ready (`json_ready`): provenance, signals, every method."""
    doc = {
        "report_version": REPORT_VERSION,
        "session_id": session_name(analysis),
        "source": str(analysis.source),
        "input_sha256": analysis.input_sha256,
        "created": analysis.created,
        "simulated": analysis.simulated,
        "software": analysis.software,
        "options": analysis.options,
        "models": analysis.models,
        "session": analysis.session,
        "warnings": list(analysis.warnings),
        "timings_s": analysis.timings_s,
        "class_names": list(CLASS_NAMES),
        "signals": _signals(analysis),
        **_signal_check(analysis),
        "methods": {variant: _method(m) for variant, m in analysis.methods.items()},
        "labels": None if analysis.labels is None else analysis.labels.to_dict(),
    }
    out: dict[str, Any] = json_ready(doc)
    return out


def report_json(analysis: Analysis) -> str:
    """`report_dict` as strict JSON text (no NaN), indented; lists of numbers on one line each."""
    return "".join(_json_lines(report_dict(analysis), "")) + "\n"


def _scalar(value: Any) -> bool:
    return value is None or isinstance(value, bool | int | float | str)


def _json_lines(value: Any, pad: str) -> Iterator[str]:
    """`value` as indented JSON (2 spaces). A list of scalars (a signal, a grid) is written on one line by
    the C encoder; the indenting pure-Python encoder took ~1 s for a 60-s session's document."""
    dump = partial(json.dumps, allow_nan=False, ensure_ascii=False)
    inner = pad + "  "
    if isinstance(value, dict) and value:
        yield "{"
        for k, (key, item) in enumerate(value.items()):
            yield f"{',' if k else ''}\n{inner}{dump(str(key))}: "
            yield from _json_lines(item, inner)
        yield f"\n{pad}}}"
    elif isinstance(value, list) and value and not all(_scalar(v) for v in value):
        yield "["
        for k, item in enumerate(value):
            yield f"{',' if k else ''}\n{inner}"
            yield from _json_lines(item, inner)
        yield f"\n{pad}]"
    else:
        yield dump(value, separators=(", ", ": "))


def _row(
    method: MethodResult, level: str, pred: LevelResult | None, score: LevelScore | None, labelled: bool
) -> dict[str, Any]:
    base = pred.base_position_m if pred is not None else None
    reliance = pred.reliance if pred is not None else None
    row: dict[str, Any] = {
        "method": method.variant,
        "level": level,
        "start_mm": pred.start_mm if pred else None,
        "end_mm": pred.end_mm if pred else None,
        "centre_mm": pred.centre_mm if pred else None,
        "confidence": pred.confidence if pred else None,
        "n_runs": pred.n_runs if pred else None,
        "abstained": pred.abstained if pred else None,
        "base_x_m": base[0] if base else None,
        "base_y_m": base[1] if base else None,
        "base_z_m": base[2] if base else None,
        "relied_on_force": reliance["force"] if reliance else None,
        "relied_on_us": reliance["us"] if reliance else None,
        "relied_on_either": reliance["either"] if reliance else None,
        "labelled": (score is not None) if labelled else None,
        "labelled_start_mm": score.labelled_mm[0] if score else None,
        "labelled_end_mm": score.labelled_mm[1] if score else None,
        "iou": score.iou if score else None,
        "correct": score.correct if score else None,
        "outcome": _outcome(pred, score) if labelled else None,
        "distance_mm": score.distance_mm if score else None,
    }
    return row


def _outcome(pred: LevelResult | None, score: LevelScore | None) -> str:
    if score is not None:
        return score.status
    return "abstained" if pred is not None and pred.abstained else "false_positive"


def levels_rows(analysis: Analysis) -> list[dict[str, Any]]:
    """Rows of levels.csv (`LEVELS_COLUMNS`): per method that ran, per level (L5 … L1) that it predicted or
    that is labelled; a method that abstained as a whole has a row (outcome `abstained`) per labelled level.
    Methods that did not run have no rows (report.json has their reason)."""
    labelled = analysis.labels is not None
    rows: list[dict[str, Any]] = []
    for method in analysis.methods.values():
        if not method.ran and method.scores is None:
            continue
        predicted = {lv.level: lv for lv in method.levels}
        scored = {s.level: s for s in method.scores.levels} if method.scores is not None else {}
        for level in LEVELS:
            if level in predicted or level in scored:
                rows.append(_row(method, level, predicted.get(level), scored.get(level), labelled))
    return rows


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def levels_csv(analysis: Analysis) -> str:
    """levels.csv: a header of `LEVELS_COLUMNS` and `levels_rows` (floats written exactly, booleans as
    true/false, missing values empty)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(LEVELS_COLUMNS)
    for row in levels_rows(analysis):
        writer.writerow([_csv_cell(row[c]) for c in LEVELS_COLUMNS])
    return buf.getvalue()

"""report.json read back, typed: the parts that the figures and the cohort tables use, built once.

`read_report(path)` gives a `ReportDocument`: the session, its labelled levels, the signals along the scan,
each method's record and the models that ran. `report_from_dict(doc, source)` does the same for a document
in hand, and `methods_from_dict(methods, source)` for the method records alone (a cohort's result.json
carries them in report.json's form). The document is what `report.document.report_dict` writes; it is not
changed. data_schema/ holds no schema of it, so the reader checks what it reads: a part it needs that is
missing or of the wrong type raises `SchemaError` naming the file and the part. Parts it does not read are
not looked at. Positions along the scan [mm]; a signal's null samples read as NaN.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

from ..errors import SchemaError
from ..evaluate.levels import SessionScores, scores_from_dict
from ..fsutil import read_json
from ..fusion.bundle import models_sha256

T = TypeVar("T")


class LevelRecord(NamedTuple):
    """One level a method reported (`results.LevelResult` as written), along the scan [mm]."""

    level: str
    start_mm: float
    end_mm: float
    centre_mm: float | None = None
    confidence: float | None = None
    abstained: bool = False


class MethodRecord(NamedTuple):
    """One method's record: whether it ran (else why not), the levels it reported and, with labels, its
    scores."""

    variant: str
    name: str
    ran: bool
    reason: str | None = None
    abstained: bool = False
    levels: tuple[LevelRecord, ...] = ()
    scores: SessionScores | None = None


class LabelledLevel(NamedTuple):
    """A labelled level with its extent along the scan [mm]."""

    level: str
    start_mm: float
    end_mm: float


class SignalsRecord(NamedTuple):
    """The signals on the grid: positions [mm], the normalised force and ultrasound signals (None when the
    session has no such signal; NaN where masked) and why a signal is missing."""

    positions_mm: tuple[float, ...]
    force: tuple[float, ...] | None
    us: tuple[float, ...] | None
    missing: Mapping[str, str]


class ModelsRecord(NamedTuple):
    """The bundle that ran: its folder, how it was found, its fingerprint (`fusion.bundle.models_sha256`)."""

    root: str
    source: str
    sha256: str


@dataclass(frozen=True)
class ReportDocument:
    """The parts of one report.json that are read back (see the module docstring)."""

    source: str
    """The file read (or what was given as `source`)."""
    session_id: str
    simulated: bool
    signals: SignalsRecord
    methods: Mapping[str, MethodRecord]
    """Per variant ('force', 'us', 'fusion'), in the document's order."""
    labelled: bool = False
    """Whether the document carries labels (`labels` not null)."""
    labels: tuple[LabelledLevel, ...] = ()
    """The labelled levels that have an extent in mm, in the document's order."""
    metadata: Mapping[str, Any] = field(default_factory=dict)
    """The recording's metadata as the report recorded it (`session.metadata`)."""
    models: ModelsRecord | None = None
    """None when the document records no models."""


def _fail(source: str, where: str, problem: str) -> SchemaError:
    return SchemaError(source, [f"{where}: {problem}"])


def _object(value: Any, source: str, where: str) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise _fail(source, where, f"must be a JSON object, not {type(value).__name__}")
    return value


def _list(value: Any, source: str, where: str) -> list[Any]:
    if not isinstance(value, list):
        raise _fail(source, where, f"must be a JSON array, not {type(value).__name__}")
    return value


def _built(build: Callable[[], T], source: str, where: str) -> T:
    """`build()`, its missing keys and unusable values raised as `SchemaError` naming `where`."""
    try:
        return build()
    except KeyError as exc:
        raise _fail(source, where, f"no {exc.args[0]!r}") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise _fail(source, where, str(exc)) from None


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def _level(doc: Any, source: str, where: str) -> LevelRecord:
    d = _object(doc, source, where)
    return _built(
        lambda: LevelRecord(
            str(d["level"]),
            float(d["start_mm"]),
            float(d["end_mm"]),
            _optional_float(d.get("centre_mm")),
            _optional_float(d.get("confidence")),
            bool(d.get("abstained", False)),
        ),
        source,
        where,
    )


def _scores(value: Any, source: str, where: str) -> SessionScores | None:
    if value is None:
        return None
    record = dict(_object(value, source, where))
    return _built(lambda: scores_from_dict(record), source, where)


def _method(variant: str, doc: Any, source: str) -> MethodRecord:
    where = f"methods/{variant}"
    d = _object(doc, source, where)
    if not isinstance(d.get("ran"), bool):
        raise _fail(source, f"{where}/ran", "must be true or false")
    levels = _list(d.get("levels"), source, f"{where}/levels")
    reason = d.get("reason")
    return MethodRecord(
        variant,
        str(d.get("name", variant)),
        d["ran"],
        None if reason is None else str(reason),
        bool(d.get("abstained", False)),
        tuple(_level(lv, source, f"{where}/levels/{k}") for k, lv in enumerate(levels)),
        _scores(d.get("scores"), source, f"{where}/scores"),
    )


def methods_from_dict(methods: Any, source: str | Path) -> dict[str, MethodRecord]:
    """The method records of a document's `methods` object (report.json's, or a cohort result.json's)."""
    source = str(source)
    return {str(v): _method(str(v), m, source) for v, m in _object(methods, source, "methods").items()}


def _samples(value: Any, source: str, where: str) -> tuple[float, ...]:
    values = _list(value, source, where)
    return _built(lambda: tuple(float("nan") if v is None else float(v) for v in values), source, where)


def _signal(value: Any, source: str, where: str) -> tuple[float, ...] | None:
    if value is None:
        return None
    return _samples(_object(value, source, where).get("values"), source, f"{where}/values")


def _signals(doc: Any, source: str) -> SignalsRecord:
    d = _object(doc, source, "signals")
    positions = _samples(d.get("positions_mm"), source, "signals/positions_mm")
    missing = _object(d.get("missing") or {}, source, "signals/missing")
    return SignalsRecord(
        positions,
        _signal(d.get("force"), source, "signals/force"),
        _signal(d.get("us"), source, "signals/us"),
        {str(k): str(v) for k, v in missing.items()},
    )


def _labelled(doc: Any, source: str, where: str) -> LabelledLevel | None:
    """A labelled level with its mm extent; None for one labelled in time only."""
    d = _object(doc, source, where)
    if d.get("start_mm") is None or d.get("end_mm") is None:
        return None
    return _built(
        lambda: LabelledLevel(str(d["level"]), float(d["start_mm"]), float(d["end_mm"])), source, where
    )


def _labels(doc: Any, source: str) -> tuple[LabelledLevel, ...]:
    if doc is None:
        return ()
    levels = _list(_object(doc, source, "labels").get("levels", []), source, "labels/levels")
    found = (_labelled(lv, source, f"labels/levels/{k}") for k, lv in enumerate(levels))
    return tuple(lv for lv in found if lv is not None)


def _models(doc: Any, source: str) -> ModelsRecord | None:
    if doc is None:
        return None
    d = _object(doc, source, "models")
    return _built(
        lambda: ModelsRecord(str(d["root"]), str(d.get("source", "")), models_sha256(d)), source, "models"
    )


def report_from_dict(doc: Any, source: str | Path = "report.json") -> ReportDocument:
    """The typed parts of the report.json document `doc` (`source` names it in errors)."""
    source = str(source)
    d = _object(doc, source, "the report")
    session_id = d.get("session_id")
    if not isinstance(session_id, str):
        raise _fail(source, "session_id", "must be a string")
    session = _object(d.get("session") or {}, source, "session")
    return ReportDocument(
        source=source,
        session_id=session_id,
        simulated=bool(d.get("simulated", False)),
        signals=_signals(d.get("signals"), source),
        methods=methods_from_dict(d.get("methods"), source),
        labelled=bool(d.get("labels")),
        labels=_labels(d.get("labels"), source),
        metadata=dict(_object(session.get("metadata") or {}, source, "session/metadata")),
        models=_models(d.get("models"), source),
    )


def read_report(path: str | Path) -> ReportDocument:
    """The report.json at `path`, typed; `DocumentError` when it is missing or not a JSON object,
    `SchemaError` naming it when a part the reader needs is missing or unusable."""
    return report_from_dict(read_json(path, what="session report"), path)

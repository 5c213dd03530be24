"""Levels in Foxglove: the recording's own channels and the analysis, in one MCAP.

`write_annotated_mcap(analysis, session, out)` writes

- every schema, channel, message (log time, publish time, sequence and bytes), attachment and metadata
  record of an MCAP input, unchanged; for a ROS 1 or ROS 2 bag, each connection as a `ros1msg` / `ros2msg`
  schema with a `ros1` / `cdr` channel and the bag's raw message bytes (other inputs, e.g. CSV or PLUS,
  have no channels to copy: only the analysis is written, and `AnnotatedMcap.copied` says so);
- `/spinefuse/annotations` (`foxglove.ImageAnnotations`, protobuf): on every frame, the level under the
  probe by each method that ran, drawn at the image's top left, stamped with the frame's time;
- `/spinefuse/scan` (JSON, schema `spinefuse.ScanState`): on every pose sample, the position along the
  scan [mm], the force and ultrasound signals there and each method's class (index and name), numeric
  fields that Foxglove's Plot panel draws on the timeline;
- `/spinefuse/events` (`foxglove.Log`): one message where the probe enters and one where it leaves each
  predicted level, per method;
- a metadata record `spinefuse.analysis` (software version, input SHA-256, the time base, the methods).

Times: the analysis messages are stamped with the session's time base (`Session.time_base`; the default,
log time, is the timeline of the copied messages). The file is written to a temporary name and renamed
when complete: an interruption leaves no partial file.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from .. import __version__
from ..arrays import FloatArray, Int64Array
from ..errors import ConfigError
from ..io.copy import copy_records, copy_writer
from ..levels.scheme import CLASS_NAMES
from ..signals.grid import position_along_mm

if TYPE_CHECKING:
    from ..io import Session
    from ..results import Analysis, MethodResult

ANNOTATIONS_TOPIC = "/spinefuse/annotations"
SCAN_TOPIC = "/spinefuse/scan"
EVENTS_TOPIC = "/spinefuse/events"
METADATA_RECORD = "spinefuse.analysis"
SCAN_SCHEMA_NAME = "spinefuse.ScanState"
OFF_SCAN = "-"
"""Level name where the probe is outside the analysed grid."""

_COLOURS: dict[str, tuple[float, float, float]] = {
    "fusion": (1.0, 0.85, 0.1),
    "force": (0.3, 0.8, 1.0),
    "us": (0.6, 1.0, 0.4),
}


def scan_state_schema(methods: list[str]) -> dict[str, Any]:
    """JSON Schema of the `/spinefuse/scan` messages for the methods that ran."""
    per_method = {
        m: {
            "type": "object",
            "properties": {"class": {"type": "integer"}, "level": {"type": "string"}},
            "required": ["class", "level"],
        }
        for m in methods
    }
    return {
        "title": SCAN_SCHEMA_NAME,
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
            },
            "position_mm": {"type": ["number", "null"]},
            "force": {"type": ["number", "null"], "description": "normalised force signal [0, 1]"},
            "us": {"type": ["number", "null"], "description": "ultrasound signal (vertebra probability)"},
            "methods": {"type": "object", "properties": per_method},
        },
        "required": ["timestamp", "position_mm", "methods"],
    }


@dataclass(frozen=True)
class AnnotatedMcap:
    """What `write_annotated_mcap` wrote."""

    path: Path
    copied: str
    """'mcap', 'ros1', 'ros2' or 'none': which channels of the input were copied."""
    copied_messages: int
    annotations: int
    scan_messages: int
    events: int


def _stamp(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _timestamp(t_ns: int) -> Any:
    from foxglove.messages import Timestamp

    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Timestamp(sec, nsec)


class _Lookup:
    """Per time: the grid sample under the probe (or -1 off the grid) and each method's class there."""

    def __init__(self, analysis: Analysis, session: Session) -> None:
        self.analysis = analysis
        self.session = session
        self.grid_mm = analysis.positions_mm
        self.ran: list[MethodResult] = [m for m in analysis.methods.values() if m.ran]
        half_step = 0.5 * float(np.median(np.diff(self.grid_mm))) if len(self.grid_mm) > 1 else 0.5
        self.lo, self.hi = float(self.grid_mm[0]) - half_step, float(self.grid_mm[-1]) + half_step

    def samples(self, t_ns: Int64Array) -> tuple[FloatArray, npt.NDArray[np.intp]]:
        """Positions along the scan [mm] at `t_ns` and the nearest grid sample (-1 when off the grid)."""
        pose = self.session.pose
        if pose is None or len(t_ns) == 0:
            return np.full(len(t_ns), np.nan), np.full(len(t_ns), -1, dtype=np.intp)
        s = position_along_mm(self.analysis.signals.axis, pose, t_ns)
        idx = np.clip(np.searchsorted(self.grid_mm, s), 1, max(len(self.grid_mm) - 1, 1))
        left = self.grid_mm[idx - 1]
        right = self.grid_mm[np.minimum(idx, len(self.grid_mm) - 1)]
        nearest = np.where(np.abs(s - left) <= np.abs(right - s), idx - 1, idx).astype(np.intp)
        nearest = np.minimum(nearest, len(self.grid_mm) - 1)
        off = ~np.isfinite(s) | (s < self.lo) | (s > self.hi)
        return s, np.where(off, -1, nearest).astype(np.intp)

    def level(self, method: MethodResult, sample: int) -> tuple[int, str]:
        if sample < 0 or method.localisation is None:
            return -1, OFF_SCAN
        cls = int(method.localisation.classes[sample])
        return cls, CLASS_NAMES[cls]


def _annotations(lookup: _Lookup) -> Iterator[tuple[int, bytes]]:
    from foxglove.messages import Color, ImageAnnotations, Point2, TextAnnotation

    frames = lookup.session.frames
    if frames is None or not lookup.ran:
        return
    t_ns = np.asarray(frames.t_ns, dtype=np.int64)
    _, samples = lookup.samples(t_ns)
    for t, sample in zip(t_ns.tolist(), samples.tolist(), strict=True):
        stamp = _timestamp(t)
        texts = []
        for row, method in enumerate(lookup.ran):
            _, name = lookup.level(method, sample)
            r, g, b = _COLOURS.get(method.variant, (1.0, 1.0, 1.0))
            texts.append(
                TextAnnotation(
                    timestamp=stamp,
                    position=Point2(x=8.0, y=8.0 + 22.0 * row),
                    text=f"{method.name}: {name}",
                    font_size=18.0,
                    text_color=Color(r=r, g=g, b=b, a=1.0),
                    background_color=Color(r=0.0, g=0.0, b=0.0, a=0.6),
                )
            )
        yield t, ImageAnnotations(texts=texts).encode()


def _value(values: FloatArray | None, sample: int) -> float | None:
    if values is None or sample < 0:
        return None
    v = float(values[sample])
    return v if np.isfinite(v) else None


def _scan_states(lookup: _Lookup) -> Iterator[tuple[int, bytes]]:
    pose = lookup.session.pose
    if pose is None:
        return
    sig = lookup.analysis.signals
    force = sig.force.values if sig.force is not None else None
    us = sig.us.values if sig.us is not None else None
    t_ns = np.asarray(pose.t_ns, dtype=np.int64)
    s, samples = lookup.samples(t_ns)
    for t, pos, sample in zip(t_ns.tolist(), s.tolist(), samples.tolist(), strict=True):
        methods = {}
        for method in lookup.ran:
            cls, name = lookup.level(method, sample)
            methods[method.variant] = {"class": cls, "level": name}
        doc = {
            "timestamp": _stamp(t),
            "position_mm": pos if np.isfinite(pos) else None,
            "force": _value(force, sample),
            "us": _value(us, sample),
            "methods": methods,
        }
        yield t, json.dumps(doc, separators=(",", ":")).encode()


def _events(lookup: _Lookup) -> list[tuple[int, bytes]]:
    """foxglove.Log where the probe first reaches and last leaves each predicted level, per method."""
    from foxglove.messages import Log, LogLevel

    pose = lookup.session.pose
    if pose is None or len(pose) == 0:
        return []
    t_ns = np.asarray(pose.t_ns, dtype=np.int64)
    s = position_along_mm(lookup.analysis.signals.axis, pose, t_ns)
    finite = np.isfinite(s)
    out: list[tuple[int, bytes]] = []
    for method in lookup.ran:
        for level in method.levels:
            inside = finite & (s >= level.start_mm) & (s <= level.end_mm)
            if not np.any(inside):
                continue
            where = np.flatnonzero(inside)
            for t, what in ((t_ns[where[0]], "enters"), (t_ns[where[-1]], "leaves")):
                text = (
                    f"{method.name}: probe {what} {level.level} ({level.start_mm:.1f}–{level.end_mm:.1f} mm "
                    f"along the scan, confidence {level.confidence:.2f}"
                    + (", abstained)" if level.abstained else ")")
                )
                log = Log(
                    timestamp=_timestamp(int(t)),
                    level=LogLevel.Info,
                    message=text,
                    name=f"spinefuse.{method.variant}",
                )
                out.append((int(t), log.encode()))
    out.sort(key=lambda item: item[0])
    return out


def write_annotated_mcap(analysis: Analysis, session: Session, out: str | Path) -> AnnotatedMcap:
    """Write the input's channels and the analysis of `analysis` (made from `session`) to `out` (.mcap).

    Raises `ConfigError` when `out` is the input itself, `RecordingError` naming the input when its
    channels cannot be copied; nothing is left at `out` then.
    """
    try:
        from foxglove.messages import ImageAnnotations, Log
    except ImportError as exc:  # pragma: no cover - the extra is part of the test install
        raise ConfigError(
            "--annotate needs the Foxglove SDK: pip install 'spinefuse[foxglove]' (package foxglove-sdk)"
        ) from exc

    out = Path(out)
    source = Path(analysis.source)
    if out.resolve() == source.resolve():
        raise ConfigError(f"{out}: the annotated MCAP must not overwrite the recording it annotates")
    lookup = _Lookup(analysis, session)
    counts = {"copied": 0, "annotations": 0, "scan": 0, "events": 0}
    with copy_writer(source, out) as writer:
        copied, counts["copied"] = copy_records(source, writer)
        channels = {}
        for topic, encoding, schema_name, schema_encoding, schema_data in (
            (ANNOTATIONS_TOPIC, "protobuf", *_foxglove_schema(ImageAnnotations)),
            (EVENTS_TOPIC, "protobuf", *_foxglove_schema(Log)),
            (
                SCAN_TOPIC,
                "json",
                SCAN_SCHEMA_NAME,
                "jsonschema",
                json.dumps(scan_state_schema([m.variant for m in lookup.ran])).encode(),
            ),
        ):
            schema_id = writer.register_schema(schema_name, schema_encoding, schema_data)
            channels[topic] = writer.register_channel(topic, encoding, schema_id)
        for key, topic, stream in (
            ("annotations", ANNOTATIONS_TOPIC, _annotations(lookup)),
            ("scan", SCAN_TOPIC, _scan_states(lookup)),
            ("events", EVENTS_TOPIC, iter(_events(lookup))),
        ):
            for seq, (t, data) in enumerate(stream):
                writer.add_message(channels[topic], log_time=t, data=data, publish_time=t, sequence=seq)
                counts[key] += 1
        writer.add_metadata(
            METADATA_RECORD,
            {
                "spinefuse": __version__,
                "input_sha256": analysis.input_sha256,
                "time_base": str(session.time_base),
                "methods": ",".join(m.variant for m in lookup.ran),
                "simulated": str(analysis.simulated).lower(),
            },
        )
    return AnnotatedMcap(
        out, copied, counts["copied"], counts["annotations"], counts["scan"], counts["events"]
    )


def _foxglove_schema(message_type: Any) -> tuple[str, str, bytes]:
    schema = message_type.get_schema()
    return str(schema.name), str(schema.encoding), bytes(schema.data)

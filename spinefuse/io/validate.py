"""Check a recording against data_schema: every problem listed, errors and warnings kept apart."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import SpinefuseError
from ..schema import validate_document
from .options import OpenOptions
from .session import Session
from .sidecar import sidecar_path

Severity = Literal["error", "warning"]

MIN_TRAVEL_MM = 5.0
"""A scan whose probe travels less than this is reported as 'the robot never moves'."""
MAX_POSITION_M = 10.0
"""Positions beyond this distance from the base look like millimetres stored as metres."""
LEVEL_ORDER = ("S1", "L5", "L4", "L3", "L2", "L1", "T12")


@dataclass(frozen=True)
class Problem:
    severity: Severity
    where: str
    message: str


@dataclass
class ValidationReport:
    source: str
    problems: list[Problem] = field(default_factory=list)
    session: Session | None = None

    @property
    def ok(self) -> bool:
        return not any(p.severity == "error" for p in self.problems)

    def add(self, severity: Severity, where: str, message: str) -> None:
        self.problems.append(Problem(severity, where, message))

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "ok": self.ok, "problems": [p.__dict__ for p in self.problems]}


def validate_recording(path: str | Path, options: OpenOptions | None = None) -> ValidationReport:
    """Open `path` and check it: metadata, labels, the streams of every role, and their consistency."""
    from . import open_session

    report = ValidationReport(str(path))
    try:
        session = open_session(path, options)
    except SpinefuseError as exc:
        report.add("error", "recording", str(exc))
        return report
    report.session = session
    _check_metadata(session, report)
    _check_labels(session, report)
    _check_streams(session, report)
    for warning in session.warnings:
        severity: Severity = "error" if warning.startswith("damaged") else "warning"
        report.add(severity, "recording", warning)
    return report


def _check_metadata(session: Session, report: ValidationReport) -> None:
    if not session.metadata:
        where = (
            "an MCAP metadata record 'spinefuse.session'"
            if session.format == "mcap"
            else f"a sidecar {sidecar_path(session.source, 'metadata')}"
        )
        report.add("error", "metadata", f"no session metadata (expected {where})")
        return
    for problem in validate_document(session.metadata, "metadata"):
        report.add("error", "metadata", problem)


def _check_labels(session: Session, report: ValidationReport) -> None:
    labels = session.labels
    if labels is None:
        report.add("warning", "labels", "no labels: the session can be analysed but not scored")
        return
    problems = validate_document(labels.to_dict() | {"schema_version": 1}, "labels")
    for problem in problems:
        report.add("error", "labels", problem)
    previous_end = -np.inf
    for seg in labels.levels:
        for a, b, unit in ((seg.start_mm, seg.end_mm, "mm"), (seg.start_ns, seg.end_ns, "ns")):
            if a is not None and b is not None and b <= a:
                report.add(
                    "error", f"labels/{seg.level}", f"end ({b} {unit}) is not after start ({a} {unit})"
                )
        start = seg.start_mm if seg.start_mm is not None else None
        if start is not None and start < previous_end:
            report.add("warning", f"labels/{seg.level}", "overlaps the previous level")
        if seg.end_mm is not None:
            previous_end = seg.end_mm
    names = [s.level for s in labels.levels if s.level in LEVEL_ORDER]
    if names != sorted(names, key=LEVEL_ORDER.index):
        report.add("warning", "labels", f"levels are not in caudal-to-cranial order: {', '.join(names)}")


def _check_streams(session: Session, report: ValidationReport) -> None:
    for choice in session.roles:
        if choice.topic is None and choice.role in ("pose", "wrench"):
            report.add("error", choice.role, f"no {choice.role} stream: {choice.reason}")
        if choice.field_rule in ("depth", "definition order"):
            report.add(
                "warning",
                choice.role,
                f"{choice.topic} holds {len(choice.passed_over) + 1} {choice.role} fields and their names "
                f"do not say which is measured: read {choice.field} by {choice.field_rule}, passed over "
                f"{'; '.join(choice.passed_over)}; name the right one with `fields` in a mapping file",
            )
    if session.frames is None and session.probability is None:
        frames = next(r for r in session.roles if r.role == "frames")
        report.add("error", "frames", f"neither ultrasound frames nor a probability stream: {frames.reason}")
    for info in session.streams:
        where = info.topic
        if info.declared_count is not None and info.declared_count != info.count:
            report.add("error", where, f"{info.declared_count} messages declared but {info.count} read")
        if info.role is None:
            continue
        if info.count < 2:
            report.add("error", where, f"{info.role} stream has {info.count} sample(s)")
        if info.duplicates:
            report.add("warning", where, f"{info.duplicates} duplicate time stamps dropped")
        if info.conflicts:
            report.add(
                "warning",
                where,
                f"{info.conflicts} samples repeat a time stamp with other values (the first kept)",
            )
        if info.out_of_order:
            report.add("warning", where, f"{info.out_of_order} samples out of time order (sorted)")
        if info.nonfinite:
            report.add("warning", where, f"{info.nonfinite} samples with NaN or infinite values")
        if info.gaps:
            longest = max(g.duration_ns for g in info.gaps) / 1e9
            what = "frame drops" if info.role == "frames" else "gaps"
            report.add("warning", where, f"{len(info.gaps)} {what} (longest {longest:.3f} s)")
    pose = session.pose
    if pose is not None and len(pose) >= 2:
        travel_mm = pose.path_length_m() * 1e3
        if travel_mm < MIN_TRAVEL_MM:
            report.add("error", pose.topic, f"the robot never moves (probe travels {travel_mm:.1f} mm)")
        reach = float(np.nanmax(np.abs(pose.position_m))) if np.isfinite(pose.position_m).any() else 0.0
        if reach > MAX_POSITION_M:
            report.add(
                "error",
                pose.topic,
                f"positions reach {reach:.1f} m from the base: millimetres stored as metres?",
            )
    wrench = session.wrench
    if wrench is not None and pose is not None and len(pose) and len(wrench):  # noqa: SIM102
        if wrench.t_ns[0] > pose.t_ns[-1] or pose.t_ns[0] > wrench.t_ns[-1]:
            report.add("error", "timing", "pose and wrench do not overlap in time (different clocks?)")

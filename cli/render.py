"""Rich tables for what the commands print to people (machines get --json)."""

from __future__ import annotations

from rich.markup import escape
from rich.table import Table

from spinefuse.errors import SpinefuseError
from spinefuse.io import Session
from spinefuse.io.validate import ValidationReport
from spinefuse.models.frame_region import FrameRegion, session_frame_region
from spinefuse.signals.convention import ConventionDecision


def force_convention_line(convention: ConventionDecision | str) -> str:
    """The `inspect` line on the along-spine force's sign convention, with its evidence."""
    if isinstance(convention, str):
        return f"Force convention: not decided ({convention})"
    line = f"Force convention: {convention.summary()}"
    return line + "".join(f"\nWarning: {w}" for w in convention.warnings)


def frame_region(session: Session) -> FrameRegion | str | None:
    """The image region of the session's frames (`models.frame_region`), the reason it could not be
    found, or None without frames."""
    try:
        return session_frame_region(session)
    except SpinefuseError as exc:
        return str(exc)


def frame_region_line(region: FrameRegion | str | None) -> str:
    """The `inspect` line on the frames' image region (what the frame CNN and the bone cue read)."""
    if region is None:
        return "Frame region: no frames"
    if isinstance(region, str):
        return f"Frame region: not decided ({region})"
    return f"Frame region: {region.summary()}"


def _rate(value: float | None) -> str:
    return "—" if value is None else f"{value:.1f}"


def session_tables(session: Session) -> list[Table | str]:
    """The header lines and the per-topic table of `spinefuse inspect`."""
    lines: list[Table | str] = [
        f"[bold]{session.source}[/bold]  format {session.format}, time base {session.time_base}, "
        f"duration {session.duration_s:.2f} s"
    ]
    topics = Table(title="Topics", title_justify="left")
    for col in ("topic", "type", "count", "rate [Hz]", "role", "gaps", "notes"):
        topics.add_column(col, justify="right" if col in ("count", "rate [Hz]", "gaps") else "left")
    for s in session.streams:
        notes = []
        if s.declared_count is not None and s.declared_count != s.count:
            notes.append(f"declared {s.declared_count}")
        if s.frame_shape:
            notes.append("frames " + "×".join(map(str, s.frame_shape)))
        if s.duplicates:
            notes.append(f"{s.duplicates} duplicates")
        if s.conflicts:
            notes.append(f"{s.conflicts} repeated times")
        if s.out_of_order:
            notes.append(f"{s.out_of_order} out of order")
        if s.nonfinite:
            notes.append(f"{s.nonfinite} NaN")
        if s.error:
            notes.append(f"[red]{s.error}[/red]")
        topics.add_row(
            s.topic,
            s.msgtype,
            str(s.count),
            _rate(s.rate_hz),
            ", ".join(s.roles) or s.role or "",
            str(len(s.gaps)),
            "; ".join(notes),
        )
    lines.append(topics)
    roles = Table(title="Roles", title_justify="left")
    for col in ("role", "stream", "why", "other candidates"):
        roles.add_column(col)
    for r in session.roles:
        roles.add_row(r.role, r.topic or "[yellow]none[/yellow]", r.reason, ", ".join(r.candidates))
    lines.append(roles)
    for r in session.roles:
        if r.topic is not None and r.field:
            passed = "".join(f"; passed over {other}" for other in r.passed_over)
            lines.append(escape(f"{r.role}: field {r.field} of {r.topic}{passed}"))
    if session.metadata:
        subject = session.metadata.get("subject_id", "?")
        lines.append(f"metadata: subject {subject}, {len(session.metadata)} fields")
    if session.labels is not None:
        lines.append(
            f"labels: {len(session.labels.levels)} levels, {len(session.labels.facets)} facet planes"
        )
    lines.extend(f"[yellow]warning:[/yellow] {w}" for w in session.warnings)
    return lines


def validation_table(report: ValidationReport) -> Table | str:
    if not report.problems:
        return f"[green]{report.source}: valid, no problems[/green]"
    table = Table(title=f"{report.source}: {'valid' if report.ok else 'INVALID'}", title_justify="left")
    for col in ("severity", "where", "problem"):
        table.add_column(col)
    for p in report.problems:
        color = "red" if p.severity == "error" else "yellow"
        table.add_row(f"[{color}]{p.severity}[/{color}]", p.where, p.message)
    return table

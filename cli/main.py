"""`spinefuse` commands. Each parses its arguments, calls one library function and renders the result."""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from spinefuse import __version__
from spinefuse.io import open_session
from spinefuse.io.validate import validate_recording
from spinefuse.signals.convention import check_choice
from spinefuse.signals.force import inspect_force_convention

from .analyze import analyze
from .capture import capture
from .cohort import app as cohort_app
from .common import (
    EXIT_INVALID,
    ForceConventionOpt,
    FormatOpt,
    RecordingArg,
    RecordingOptions,
    console,
    err_console,
    print_json,
    recording_options,
    user_errors,
)
from .facet import facet
from .figures import figures
from .label import label
from .render import force_convention_line, frame_region, frame_region_line, session_tables, validation_table
from .replay import replay
from .reproduce import reproduce
from .simulate import app as simulate_app
from .train import app as train_app
from .train_bundle import train_bundle_cmd

app = typer.Typer(
    name="spinefuse",
    help="Force-ultrasound fusion for robotic spine ultrasound.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

app.command()(analyze)
app.command()(capture)
app.command()(facet)
app.command()(replay)
app.command()(figures)
app.command()(label)
app.command()(reproduce)
app.add_typer(cohort_app, name="cohort")
app.add_typer(simulate_app, name="simulate")
train_app.command("bundle")(train_bundle_cmd)
app.add_typer(train_app, name="train")

JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")]


@app.command()
@recording_options
def inspect(
    recording: RecordingArg,
    json_out: JsonOpt = False,
    fmt: FormatOpt = None,
    force_convention: ForceConventionOpt = "auto",
    *,
    reading: RecordingOptions,
) -> None:
    """Show topics, types, counts, rates, roles, time base and gaps of a recording, the sign
    convention of its force with the evidence, and the image region of its frames."""
    with user_errors():
        session = open_session(recording, reading.open_options(), fmt=fmt)
        convention = inspect_force_convention(session, check_choice(force_convention, "--force-convention"))
        region = frame_region(session)
    if json_out:
        doc = session.summary()
        doc["force_convention"] = convention if isinstance(convention, str) else convention.to_dict()
        doc["frame_region"] = region if region is None or isinstance(region, str) else region.to_dict()
        print_json(doc)
        return
    for item in session_tables(session):
        console.print(item)
    console.print(force_convention_line(convention), markup=False, soft_wrap=True)
    console.print(frame_region_line(region), markup=False, soft_wrap=True)


@app.command()
@recording_options
def validate(
    recording: RecordingArg,
    json_out: JsonOpt = False,
    *,
    reading: RecordingOptions,
) -> None:
    """Check a recording against data_schema; list every problem; exit 2 when there are errors."""
    with user_errors():
        report = validate_recording(recording, reading.open_options())
    if json_out:
        print_json(report.to_dict())
    else:
        console.print(validation_table(report))
    if not report.ok:
        raise typer.Exit(EXIT_INVALID)


@app.command()
def version() -> None:
    """Print the spinefuse version."""
    console.print(f"spinefuse {__version__}")


def run() -> None:
    """Console entry point: never lets a traceback reach the user."""
    try:
        app()
    except Exception as exc:  # a bug: say so in one line rather than dumping a traceback
        err_console.print(
            f"Error: internal error ({type(exc).__name__}: {exc}); please report it", markup=False
        )
        sys.exit(3)


if __name__ == "__main__":  # `python -m spinefuse_cli.main ...` (benchmarks run the CLI this way)
    run()

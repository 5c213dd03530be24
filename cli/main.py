"""`spinefuse` commands. Each parses its arguments, calls one library function and renders the result.

Start-up: `run()` imports only the module of the command named on the command line (`spinefuse analyze
--help` never imports the simulator, the trainers or numpy); `app`, the whole command tree, is built on
first access (`spinefuse --help`, tests)."""

from __future__ import annotations

import importlib
import sys
from typing import Annotated, Any

import typer

from spinefuse import __version__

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

_COMMANDS: dict[str, tuple[str, str]] = {
    "analyze": ("analyze", "analyze"),
    "capture": ("capture", "capture"),
    "facet": ("facet", "facet"),
    "replay": ("replay", "replay"),
    "figures": ("figures", "figures"),
    "label": ("label", "label"),
    "reproduce": ("reproduce", "reproduce"),
}
"""Commands defined in other modules: name → (module of this package, function)."""
_GROUPS: dict[str, tuple[str, str]] = {
    "cohort": ("cohort", "app"),
    "simulate": ("simulate", "app"),
    "train": ("train", "app"),
}
"""Command groups defined in other modules: name → (module, its `typer.Typer`)."""


_OWN = ("inspect", "validate", "version")
"""Commands defined in this module."""


def _load(module: str, attribute: str) -> Any:
    return getattr(importlib.import_module(f".{module}", __package__), attribute)


def build_app(only: str | None = None) -> typer.Typer:
    """The command tree; with `only` (a command or group name), just that one besides the commands of this
    module (cheap to register: they import what they use when they run)."""
    tree = typer.Typer(
        name="spinefuse",
        help="Force-ultrasound fusion for robotic spine ultrasound.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )
    for name, (module, attribute) in _COMMANDS.items():
        if only is None or only == name:
            tree.command()(_load(module, attribute))
    for name, (module, attribute) in _GROUPS.items():
        if only is None or only == name:
            group = _load(module, attribute)
            if name == "train":
                group.command("bundle")(_load("train_bundle", "train_bundle_cmd"))
            tree.add_typer(group, name=name)
    tree.command()(inspect)
    tree.command()(validate)
    tree.command()(version)
    return tree


JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")]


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
    from spinefuse.io import open_session
    from spinefuse.signals.convention import check_choice
    from spinefuse.signals.session import inspect_force_convention

    from .render import force_convention_line, frame_region, frame_region_line, session_tables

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


@recording_options
def validate(
    recording: RecordingArg,
    json_out: JsonOpt = False,
    *,
    reading: RecordingOptions,
) -> None:
    """Check a recording against data_schema; list every problem; exit 2 when there are errors."""
    from spinefuse.io.validate import validate_recording

    from .render import validation_table

    with user_errors():
        report = validate_recording(recording, reading.open_options())
    if json_out:
        print_json(report.to_dict())
    else:
        console.print(validation_table(report))
    if not report.ok:
        raise typer.Exit(EXIT_INVALID)


def version() -> None:
    """Print the spinefuse version."""
    console.print(f"spinefuse {__version__}")


def run() -> None:
    """Console entry point: never lets a traceback reach the user."""
    name = sys.argv[1] if len(sys.argv) > 1 else None
    known = name in _COMMANDS or name in _GROUPS or name in _OWN
    try:
        (build_app(name) if known else build_app())()
    except Exception as exc:  # a bug: say so in one line rather than dumping a traceback
        err_console.print(
            f"Error: internal error ({type(exc).__name__}: {exc}); please report it", markup=False
        )
        sys.exit(3)


def __getattr__(name: str) -> Any:
    """`app`: the whole command tree, built on first access."""
    if name == "app":
        tree = build_app()
        globals()["app"] = tree
        return tree
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if __name__ == "__main__":  # `python -m spinefuse_cli.main ...` (benchmarks run the CLI this way)
    run()

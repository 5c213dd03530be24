"""`spinefuse label`: mark each level's extent in the browser; import and export per-frame CSV labels."""

from __future__ import annotations

import webbrowser
from pathlib import Path
from typing import Annotated

import typer

from spinefuse.errors import ConfigError

from .common import FormatOpt, MappingOpt, RecordingArg, TimeBaseOpt, console, open_options, user_errors


def label(
    recording: RecordingArg,
    port: Annotated[int, typer.Option(help="Port on 127.0.0.1 to serve the page on.")] = 8765,
    models: Annotated[
        Path | None,
        typer.Option(
            "--models",
            help="Model bundle: its frame CNN draws the ultrasound trace, its prediction is where the levels "
            "start when there are no labels (default: the bundle `analyze` uses, the shipped one included).",
        ),
    ] = None,
    no_models: Annotated[
        bool, typer.Option("--no-models", help="Use no model bundle (no prediction, no trace from frames).")
    ] = False,
    labels: Annotated[
        Path | None, typer.Option("--labels", help="Labels file (default: the recording's labels sidecar).")
    ] = None,
    import_csv: Annotated[
        Path | None,
        typer.Option(
            "--import-csv", help="Write the labels from a per-frame CSV (frame or t_ns, class); no page."
        ),
    ] = None,
    export_csv: Annotated[
        Path | None, typer.Option("--export-csv", help="Write the saved labels as a per-frame CSV; no page.")
    ] = None,
    into_mcap: Annotated[
        Path | None,
        typer.Option("--into-mcap", help="Write a copy of the MCAP with the saved labels attached; no page."),
    ] = None,
    annotator: Annotated[str, typer.Option(help="Who labels (recorded in the labels file).")] = "",
    browser: Annotated[bool, typer.Option(help="Open the page in the default browser.")] = True,
    time_base: TimeBaseOpt = None,
    mapping: MappingOpt = None,
    fmt: FormatOpt = None,
) -> None:
    """Label the vertebral levels of a recording on a local web page (Ctrl-C to stop serving)."""
    from spinefuse.label import LabelServer, open_workspace
    from spinefuse.label.document import write_labelled_copy
    from spinefuse.label.workspace import export_frame_labels, import_frame_labels, label_bundle, saved_labels

    with user_errors():
        options = open_options(time_base, mapping)
        bundle, no_bundle = None, None
        if models is not None and no_models:
            raise ConfigError("--models and --no-models exclude each other")
        if not no_models and import_csv is None and export_csv is None and into_mcap is None:
            bundle, no_bundle = label_bundle(models)
        workspace = open_workspace(recording, options, bundle=bundle, labels_file=labels, fmt=fmt)
        if no_bundle:
            workspace.notes.append(no_bundle)
        if import_csv is not None:
            n, backup = import_frame_labels(workspace, import_csv, annotator)
            kept = f" (previous file kept as {backup})" if backup else ""
            console.print(f"{n} levels written to {workspace.labels_file}{kept}", markup=False)
            return
        if export_csv is not None:
            n = export_frame_labels(workspace, export_csv)
            console.print(f"{n} frames written to {export_csv}", markup=False)
            return
        if into_mcap is not None:
            write_labelled_copy(recording, saved_labels(workspace), into_mcap)
            console.print(f"{into_mcap}: a copy of {recording.name} with its labels attached", markup=False)
            return
        server = LabelServer(workspace, port=port, annotator=annotator)
    for note in workspace.notes:
        console.print(note, markup=False)
    console.print(f"Labelling {recording.name} at {server.url} (Ctrl-C to stop)", markup=False)
    if browser:
        webbrowser.open(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()
    if workspace.draft_file.is_file():
        console.print(
            f"unsaved edits are kept in {workspace.draft_file}; they reopen next time", markup=False
        )
    console.print(f"saved {server.saves} time(s); labels: {workspace.labels_file}", markup=False)

"""`spinefuse label`: mark each level's extent in the browser; import and export per-frame CSV labels."""

from __future__ import annotations

import webbrowser
from pathlib import Path
from typing import Annotated

import typer

from .common import FormatOpt, MappingOpt, RecordingArg, TimeBaseOpt, console, open_options, user_errors


def label(
    recording: RecordingArg,
    port: Annotated[int, typer.Option(help="Port on 127.0.0.1 to serve the page on.")] = 8765,
    models: Annotated[
        Path | None,
        typer.Option("--models", help="Model bundle whose prediction the levels start from (no labels yet)."),
    ] = None,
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
    annotator: Annotated[str, typer.Option(help="Who labels (recorded in the labels file).")] = "",
    browser: Annotated[bool, typer.Option(help="Open the page in the default browser.")] = True,
    time_base: TimeBaseOpt = None,
    mapping: MappingOpt = None,
    fmt: FormatOpt = None,
) -> None:
    """Label the vertebral levels of a recording on a local web page (Ctrl-C to stop serving)."""
    from spinefuse.label import LabelServer, labels_document, open_workspace, save_labels
    from spinefuse.label.document import extents_from_frames, read_frame_csv

    with user_errors():
        options = open_options(time_base, mapping)
        bundle = None
        if models is not None and import_csv is None and export_csv is None:
            from spinefuse.fusion.bundle import load_bundle

            bundle = load_bundle(models)
        workspace = open_workspace(recording, options, bundle=bundle, labels_file=labels, fmt=fmt)
        if import_csv is not None:
            classes = read_frame_csv(import_csv, workspace.frame_t_ns)
            extents = extents_from_frames(classes, workspace.frame_positions_mm, str(import_csv))
            doc = labels_document(extents, workspace.sha256, annotator=annotator)
            backup = save_labels(workspace.labels_file, doc)
            kept = f" (previous file kept as {backup})" if backup else ""
            console.print(f"{len(extents)} levels written to {workspace.labels_file}{kept}", markup=False)
            return
        if export_csv is not None:
            from spinefuse.errors import ConfigError
            from spinefuse.label.document import extents_of, frame_csv, read_labels

            if not workspace.labels_file.is_file():
                raise ConfigError(f"{workspace.labels_file}: no labels to export")
            extents = extents_of(read_labels(workspace.labels_file, workspace.sha256))
            text = frame_csv(extents, workspace.frame_t_ns, workspace.frame_positions_mm)
            export_csv.write_text(text, encoding="utf-8")
            console.print(f"{len(workspace.frame_t_ns)} frames written to {export_csv}", markup=False)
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

"""`spinefuse analyze`: one recording → the three methods → report files and a short table."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from spinefuse.checks import check_at_least
from spinefuse.notice import simulated_notice

from .common import (
    BackendOpt,
    ForceConventionOpt,
    FormatOpt,
    ModelsOpt,
    PrecisionOpt,
    RecordingArg,
    RecordingOptions,
    RelianceOpt,
    StrideOpt,
    console,
    err_console,
    print_json,
    progress_bar,
    recording_options,
    user_errors,
)


@recording_options
def analyze(
    recording: RecordingArg,
    models: ModelsOpt = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Report folder (default: <recording>-report beside the recording)."),
    ] = None,
    stride: StrideOpt = 3,
    backend: BackendOpt = "auto",
    precision: PrecisionOpt = "fp32",
    reliance: RelianceOpt = True,
    abstain_below: Annotated[
        float,
        typer.Option(
            "--abstain-below",
            min=0.0,
            max=1.0,
            help="Report a level whose calibrated confidence is below this as abstained (not found).",
        ),
    ] = 0.5,
    force_convention: ForceConventionOpt = "auto",
    fusion_design: Annotated[
        str | None,
        typer.Option(
            "--fusion-design",
            help="How fusion combines force and ultrasound: early (the paper's MS-TCN), early-dropout, "
            "late or gated (default: the design the bundle chose on validation).",
        ),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print report.json instead of the table.")] = False,
    annotate: Annotated[
        Path | None,
        typer.Option(
            "--annotate",
            help="Also write an MCAP with the recording's channels and the levels as Foxglove messages.",
        ),
    ] = None,
    signal_check: Annotated[
        bool,
        typer.Option(
            "--signal-check/--no-signal-check",
            help="Check each signal for a vertebral pattern first; a method whose signals fail abstains.",
        ),
    ] = True,
    fmt: FormatOpt = None,
    *,
    reading: RecordingOptions,
) -> None:
    """Locate L5…L1 by force only, ultrasound only and fusion; score them when labelled; write reports."""
    entered = time.perf_counter()
    from spinefuse.report.figure_process import FigureProcess

    figure = FigureProcess()  # first: the helper imports matplotlib while this process works
    from rich.table import Table

    from spinefuse.analyze import AnalyzeOptions, analyze_session, default_report_dir
    from spinefuse.checks import check_option
    from spinefuse.fusion.bundle import load_default_bundle
    from spinefuse.fusion.designs import DESIGNS
    from spinefuse.fusion.localiser import LocaliseConfig
    from spinefuse.models.backends import PRECISIONS
    from spinefuse.models.scoring_config import ScoringConfig
    from spinefuse.report import report_dict, terminal_table, write_report
    from spinefuse.signals.convention import check_choice
    from spinefuse.signals.quality import SignalCheckConfig

    from . import STARTED

    imported = time.perf_counter()
    with user_errors(), figure:
        chosen_precision = check_option("--precision", precision, PRECISIONS)
        design = None if fusion_design is None else check_option("--fusion-design", fusion_design, DESIGNS)
        options = reading.open_options()
        check_at_least("--stride", stride, 1)
        scoring = ScoringConfig(stride=stride, backend=backend, precision=chosen_precision)
        bundle = load_default_bundle(models)
        loaded = time.perf_counter()
        target = out if out is not None else default_report_dir(recording)
        session = None
        if annotate is not None:  # opened here and kept: analysed, then annotated, read once
            from spinefuse.io import open_session

            session = open_session(recording, options, fmt=fmt)
        opened = time.perf_counter()
        with progress_bar() as bar:
            task = bar.add_task("analysing", total=None)
            analysis = analyze_session(
                recording,
                bundle,
                AnalyzeOptions(
                    scoring=scoring,
                    reliance=reliance,
                    levels=LocaliseConfig(abstain_below=abstain_below, fusion_design=design),
                    force_convention=check_choice(force_convention, "--force-convention"),
                    signal_check=SignalCheckConfig.preset("default" if signal_check else "off"),
                ),
                open_options=options,
                progress=lambda stage, done, total: bar.update(
                    task, description=stage, completed=done, total=total
                ),
                fmt=fmt,
                session=session,
            )
        before = {
            "startup": entered - STARTED,
            "imports": imported - entered,
            "load_models": loaded - imported,
        }
        if session is not None:
            before["open"] = opened - loaded
        stages = dict(analysis.timings_s)
        analysis.timings_s.clear()
        analysis.timings_s.update(before | stages)  # in the order they ran
        files = write_report(analysis, target, timed=True, figure=figure.png)
        annotated = None
        if annotate is not None and session is not None:
            from spinefuse.report.annotate import write_annotated_mcap

            annotated = write_annotated_mcap(analysis, session, annotate)
    if json_out:
        print_json(report_dict(analysis))
        return
    console.print(f"models: {bundle.root} ({bundle.source})", markup=False, soft_wrap=True)
    if analysis.frame_scoring:
        console.print(f"frame CNN: {analysis.frame_scoring}", markup=False, soft_wrap=True)
    if analysis.simulated:
        console.print(f"Data: {simulated_notice(1)}.")
    for warning in analysis.warnings:
        err_console.print(f"Warning: {warning}", markup=False)
    headers, rows = terminal_table(analysis)
    table = Table(*headers, title=f"Levels of {recording.name}")
    for row in rows:
        table.add_row(*row)
    console.print(table)
    for method in analysis.methods.values():
        if not method.ran:
            verdict = "abstained" if method.abstained else "not run"
            console.print(f"{method.name}: {verdict} ({method.reason})", markup=False)
    console.print(f"report: {files.html} (also report.md, report.json, levels.csv, levels.png)", markup=False)
    if annotated is not None:
        copied = (
            "no input channels" if annotated.copied == "none" else f"{annotated.copied_messages} messages"
        )
        console.print(
            f"annotated: {annotated.path} ({copied} copied; {annotated.annotations} frame annotations, "
            f"{annotated.events} level events)",
            markup=False,
        )

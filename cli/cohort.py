"""`spinefuse cohort run|report`: `analyze` over a cohort manifest (cached, local or on a Dask cluster) and
its tables."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from spinefuse.checks import check_at_least
from spinefuse.errors import ConfigError
from spinefuse.notice import simulated_notice

from .common import (
    EXIT_ERROR,
    BackendOpt,
    ForceConventionOpt,
    ModelsOpt,
    PrecisionOpt,
    RelianceOpt,
    StrideOpt,
    console,
    count_bar,
    err_console,
    user_errors,
)

if TYPE_CHECKING:
    from spinefuse.cohort import CohortReport, SessionOutcome

app = typer.Typer(
    help="Analyse every session of a cohort manifest (cached, resumable, local or on a Dask cluster) and "
    "tabulate the results.",
    no_args_is_help=True,
)


def _print_tables(report: CohortReport) -> None:
    from spinefuse.levels.scheme import METHOD_NAMES

    results = report.results
    if results.simulated == "yes":
        console.print(f"Data: {simulated_notice()}.")
    elif results.simulated == "some":
        n = sum(1 for s in results.completed if s.simulated)
        console.print(f"Data: {simulated_notice(n, len(results.completed))}.")
    table = Table(
        "Group",
        "Method",
        "Sessions",
        "Correct",
        "Abstained/wrong/missed/false+",
        "Distance [mm]",
        title="Levels by BMI group",
    )
    for row in report.rows:
        if row.grouping not in ("all", "bmi"):
            continue
        distance = "–"
        if row.distance_mean_mm is not None:
            distance = f"{row.distance_mean_mm:.2f}"
            if row.distance_std_mm is not None:
                distance += f" ± {row.distance_std_mm:.2f}"
        table.add_row(
            "all sessions" if row.grouping == "all" else f"BMI {row.group}",
            METHOD_NAMES.get(row.method, row.method),
            f"{row.n_scored}/{row.n_sessions}",
            f"{row.n_correct}/{row.n_levels}",
            f"{row.n_abstained}/{row.n_wrong}/{row.n_missed}/{row.n_false_positives}",
            distance,
        )
    console.print(table)
    for failure in results.failures:
        err_console.print(f"Error: {failure.error}", markup=False, soft_wrap=True)
    console.print(
        f"tables: {report.files.html} (also report.md, groups.csv, sessions.csv, failures.csv)",
        markup=False,
        soft_wrap=True,
    )


@app.command("run")
def run_cmd(
    manifest: Annotated[
        Path, typer.Argument(help="Cohort manifest (data_schema/cohort_manifest.schema.json).")
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Output folder: sessions/<id>/ reports, run.json, report/ tables.")
    ],
    models: ModelsOpt = None,
    workers: Annotated[int, typer.Option(help="Local worker processes (each loads the models once).")] = 1,
    scheduler: Annotated[
        str | None,
        typer.Option(
            help="Dask scheduler address, e.g. tcp://host:8786: run the sessions on that cluster instead "
            "(needs dask.distributed, the cluster extra; every worker must see the recordings, models "
            "and --out)."
        ),
    ] = None,
    dataset: Annotated[str | None, typer.Option(help="Only the sessions of this manifest dataset.")] = None,
    split: Annotated[
        str | None, typer.Option(help="Only the sessions of the subjects in this manifest split.")
    ] = None,
    stride: StrideOpt = 3,
    backend: BackendOpt = "auto",
    precision: PrecisionOpt = "fp32",
    reliance: RelianceOpt = True,
    force_convention: ForceConventionOpt = "auto",
    threads: Annotated[
        int | None,
        typer.Option(help="Torch threads per session (default: cores / workers locally, 1 on Dask)."),
    ] = None,
    report: Annotated[bool, typer.Option(help="Write the cohort tables (report/) after the run.")] = True,
) -> None:
    """Analyse every session (cached results are reused); list broken sessions; exit 1 when none succeeded."""
    from spinefuse.analyze import AnalyzeOptions
    from spinefuse.checks import check_option
    from spinefuse.cohort import run_cohort, write_cohort_report
    from spinefuse.fusion.bundle import find_bundle
    from spinefuse.models.backends import PRECISIONS
    from spinefuse.models.scoring_config import ScoringConfig
    from spinefuse.signals.convention import check_choice

    with user_errors():
        chosen_precision = check_option("--precision", precision, PRECISIONS)
        check_at_least("--stride", stride, 1)
        options = AnalyzeOptions(
            scoring=ScoringConfig(stride=stride, backend=backend, precision=chosen_precision),
            reliance=reliance,
            force_convention=check_choice(force_convention, "--force-convention"),
        )
        try:
            with count_bar("analysing sessions") as sessions_done:

                def on_done(outcome: SessionOutcome, done: int, total: int) -> None:
                    sessions_done(done, total)

                result = run_cohort(
                    manifest,
                    find_bundle(models).path,
                    out,
                    options=options,
                    workers=workers,
                    scheduler=scheduler,
                    progress=on_done,
                    dataset=dataset,
                    split=split,
                    threads=threads,
                )
        except OSError as exc:
            raise ConfigError(f"{out}: cannot write the results ({exc})") from None
    for outcome in result.failed:
        err_console.print(f"Error: {outcome.error}", markup=False, soft_wrap=True)
    counts = result.counts
    console.print(
        f"{len(result.outcomes)} sessions: {counts['computed']} computed, {counts['cached']} cached, "
        f"{counts['failed']} failed ({result.executor}, {result.wall_s:.1f} s, "
        f"{result.sessions_per_min:.1f} sessions/min); summary: {result.summary}",
        markup=False,
        soft_wrap=True,
    )
    if not result.ok:
        err_console.print("Error: no session could be analysed", markup=False)
        raise typer.Exit(EXIT_ERROR)
    if all(o.simulated for o in result.outcomes if o.ok):
        console.print(f"Data: {simulated_notice()}.")
    if report:
        with user_errors():
            written = write_cohort_report(result.out_dir)
        console.print(
            f"tables: {written.files.html} (also report.md and CSV files)", markup=False, soft_wrap=True
        )


@app.command("report")
def report_cmd(
    out: Annotated[Path, typer.Argument(help="Output folder of `spinefuse cohort run` (with run.json).")],
) -> None:
    """Tabulate a cohort run: levels per method by subject, BMI group, set point, speed; failures."""
    from spinefuse.cohort import write_cohort_report

    with user_errors():
        try:
            report = write_cohort_report(out)
        except OSError as exc:
            raise ConfigError(f"{out}: cannot write the tables ({exc})") from None
    _print_tables(report)

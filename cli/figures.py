"""`spinefuse figures RESULTS_DIR --out DIR`: every table and figure of the paper from a results folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import console, user_errors


def figures(
    results_dir: Annotated[
        Path,
        typer.Argument(
            help="Results folder as `spinefuse reproduce` writes it: cnn/study.json, fusion/fusion.json, "
            "cohort/ (a cohort run), facet/facets.json; any may be missing."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder: PDF/SVG/PNG, Markdown/CSV, index.")],
    force_figures: Annotated[
        bool,
        typer.Option("--force-figures/--no-force-figures", help="Simulate and draw the force figures."),
    ] = True,
) -> None:
    """Regenerate the paper's tables and figures; a missing input skips its figures (the index says so)."""
    from spinefuse.errors import ConfigError
    from spinefuse.figures import make_figures

    with user_errors():
        if not results_dir.is_dir():
            raise ConfigError(f"{results_dir}: no such folder")
        with console.status("drawing the figures"):
            index, results = make_figures(results_dir, out, force_figures=force_figures)
    for r in results:
        if r.skipped:
            console.print(f"skipped {r.name}: {r.reason}", markup=False)
        else:
            console.print(f"wrote {r.name}", markup=False)
    console.print(f"index: {index}", markup=False)

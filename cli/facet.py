"""`spinefuse facet SWEEP --model CKPT`: the left and right facet planes of a paramedian-sagittal sweep."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from spinefuse.facet.evaluate import CLINICAL_THRESHOLD_MM, DEFAULT_MIN_SEPARATION_MM, SIDES
from spinefuse.notice import simulated_notice

from .common import console, count_bar, print_json, user_errors


def facet(
    sweep: Annotated[
        Path, typer.Argument(help="Paramedian-sagittal sweep recording (MCAP, bag, PLUS or CSV) with frames.")
    ],
    model: Annotated[
        Path,
        typer.Option("--model", help="Facet-classifier checkpoint (.safetensors + .json, `train facet`)."),
    ],
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON (with every frame's score).")] = False,
    min_separation: Annotated[
        float, typer.Option(help="Minimum distance between the two planes, in mm.")
    ] = DEFAULT_MIN_SEPARATION_MM,
    first_side: Annotated[
        str | None,
        typer.Option(
            help="Side crossed first: right or left (default: the metadata's sweep_first_side, else its "
            "scan_direction)."
        ),
    ] = None,
    stride: Annotated[int, typer.Option(help="Score every N-th frame (1: every frame).")] = 1,
) -> None:
    """Score every frame with the facet classifier; the two most probable frames are the facet planes."""
    from spinefuse.facet import detect_facets
    from spinefuse.models.scoring_config import ScoringConfig

    with user_errors():
        scoring = ScoringConfig(stride=stride)
        if json_out:
            result = detect_facets(
                sweep, model, min_separation_mm=min_separation, scoring=scoring, first_side=first_side
            )
        else:
            with count_bar("scoring frames") as progress:
                result = detect_facets(
                    sweep,
                    model,
                    min_separation_mm=min_separation,
                    scoring=scoring,
                    first_side=first_side,
                    progress=progress,
                )
    if json_out:
        print_json(result.to_dict())
        return
    if result.simulated:
        console.print(f"Data: {simulated_notice(1)}.")
    console.print(
        f"{result.source}: level {result.level or '?'}, {len(result.t_ns)} frames scored; "
        f"{result.first_side} side crossed first; planes ≥ {result.min_separation_mm:g} mm apart"
    )
    table = Table(title="Facet planes", title_justify="left")
    for col in ("side", "along sweep [mm]", "base x, y, z [m]", "probability", "labelled [mm]", "error [mm]"):
        table.add_column(escape(col), justify="left" if col in ("side", "base x, y, z [m]") else "right")
    for side in SIDES:
        p = result.planes[side]
        where = ", ".join(f"{v:.4f}" for v in p.base_position_m) if p.base_position_m else "–"
        error = "–"
        if p.error_mm is not None:
            mark = "" if p.error_mm < CLINICAL_THRESHOLD_MM else f" (≥ {CLINICAL_THRESHOLD_MM:g} mm)"
            error = f"{p.error_mm:.2f}{mark}"
        table.add_row(
            side,
            f"{p.position_mm:.2f}",
            where,
            f"{p.probability:.3f}",
            f"{p.labelled_mm:.2f}" if p.labelled_mm is not None else "–",
            error,
        )
    console.print(table)

"""`spinefuse reproduce --preset paper [--quick] --out DIR`: the paper's experiment on a simulated cohort."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spinefuse.notice import SIMULATED

from .common import console, stage_bar, user_errors


def reproduce(
    out: Annotated[Path, typer.Option("--out", help="Results folder (resumed when it exists).")],
    preset: Annotated[str, typer.Option(help="Experiment preset: paper (Table I's cohort).")] = "paper",
    quick: Annotated[
        bool,
        typer.Option(
            "--quick",
            help="≤ 20 min on a 2-core CPU: 6/4/4 subjects, 96×72 frames, quick CNN (3 epochs, 64 px), "
            "resnet18 only, 2 folds, 25 fusion epochs, 1 seed.",
        ),
    ] = False,
    imagenet_weights: Annotated[
        str | None,
        typer.Option(
            help="ImageNet weights (local state dict or 'download'): also trains the fine-tune modes."
        ),
    ] = None,
    no_facet: Annotated[bool, typer.Option("--no-facet", help="Skip the facet stage.")] = False,
    workers: Annotated[int, typer.Option(help="Processes simulating the cohort.")] = 1,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Simulate → CNN study → fusion study → bundle → cohort run → facets → figures → summary.md."""
    from dataclasses import replace

    from spinefuse.reproduce import ReproduceConfig
    from spinefuse.reproduce import reproduce as run

    with user_errors():
        config = ReproduceConfig.preset(preset, quick=quick, workers=workers, seed=seed, facet=not no_facet)
        if imagenet_weights:
            config = replace(config, cnn=replace(config.cnn, imagenet=imagenet_weights))
        with stage_bar("starting") as progress:
            result = run(out, config, progress=progress)
    for stage in result.skipped:
        console.print(f"{stage}: already complete, skipped", markup=False)
    for stage, why in result.failed.items():
        console.print(f"{stage}: failed ({why})", markup=False)
    console.print(f"ran {', '.join(result.ran) or 'nothing'} in {result.wall_s:.0f} s", markup=False)
    console.print(f"summary ({SIMULATED}): {result.summary}", markup=False)

"""`spinefuse simulate session|cohort`: simulated scans with known truth (clearly labelled as simulated)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spinefuse.checks import parse_frame_size
from spinefuse.errors import ConfigError
from spinefuse.notice import SIMULATED
from spinefuse.protocol import OPTIMAL_SPEED_MM_S
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse.sim.corruptions import CorruptionRates
from spinefuse.sim.families import get_family, list_families
from spinefuse.sim.request import SessionRequest, simulate_requested_session

from .common import console, count_bar, user_errors

app = typer.Typer(
    help="Simulate subjects and robotic scans (output is marked as simulated).", no_args_is_help=True
)

FrameSizeOpt = Annotated[
    str,
    typer.Option(
        "--frame-size",
        help="Frame width x height in pixels, e.g. 256x192 (the paper's frame grabber: 800x600).",
    ),
]
SeedOpt = Annotated[int, typer.Option("--seed", help="Random seed: the same seed gives the same files.")]
CorruptOpt = Annotated[str, typer.Option("--corruptions", help="Corruption rates: 'none' or 'paper'.")]
FamilyOpt = Annotated[
    str | None,
    typer.Option(
        "--family",
        help=f"Randomisation family: {', '.join(list_families())} (default: none, the paper's simulator).",
    ),
]


@app.command("session")
def session_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output MCAP file.")],
    bmi: Annotated[
        float | None, typer.Option(help="Body-mass index [kg/m²] (default: drawn in 20–30).")
    ] = None,
    sex: Annotated[str | None, typer.Option(help="female or male (default: drawn).")] = None,
    muscularity: Annotated[float | None, typer.Option(help="0 (slight) … 1 (very muscular).")] = None,
    setpoint: Annotated[
        float | None,
        typer.Option(
            "--setpoint", help="Force set point [N] (default: 10 below BMI 23, 15 from 23, the paper's rule)."
        ),
    ] = None,
    speed: Annotated[float, typer.Option("--speed", help="Scan speed [mm/s].")] = OPTIMAL_SPEED_MM_S,
    frame_size: FrameSizeOpt = "800x600",
    corruptions: CorruptOpt = "none",
    seed: SeedOpt = 0,
    subject_id: Annotated[str, typer.Option(help="Subject id written into the metadata.")] = "SIM-01",
    family: FamilyOpt = None,
) -> None:
    """Simulate one transverse scan from the sacrum to L1 and write it as MCAP."""
    with user_errors():
        request = SessionRequest(
            bmi=bmi,
            sex=sex,
            muscularity=muscularity,
            setpoint_n=setpoint,
            speed_mm_s=speed,
            frame_size=parse_frame_size(frame_size),
            corruptions=corruptions,
            seed=seed,
            subject_id=subject_id,
            family=family,
        )
        with count_bar("simulating frames") as progress:
            result, fam, force = simulate_requested_session(out, request, progress=progress)
    subject = result.subject
    console.print(
        f"wrote {result.path}: {SIMULATED} subject {subject.subject_id} (BMI {subject.bmi}, "
        f"{subject.sex}), {force:g} N, {result.metadata['speed_mm_s']:g} mm/s, {result.duration_s:.1f} s, "
        f"{result.n_frames} frames, {len(result.labels['levels'])} labelled levels, family {fam.name}"
    )


@app.command("cohort")
def cohort_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output folder (sessions and cohort.manifest.json).")],
    preset: Annotated[str, typer.Option(help="Cohort preset: 'paper' (Table I of the paper).")] = "paper",
    subjects: Annotated[
        int | None, typer.Option(help="Subjects per dataset (default: the paper's 19/13/19).")
    ] = None,
    datasets: Annotated[str, typer.Option(help="Datasets to simulate, e.g. '1,2,3' or '2'.")] = "1,2,3",
    frame_size: FrameSizeOpt = "800x600",
    corruptions: CorruptOpt = "paper",
    seed: SeedOpt = 0,
    workers: Annotated[int, typer.Option(help="Parallel worker processes.")] = 1,
    family: FamilyOpt = None,
) -> None:
    """Simulate a cohort mirroring the paper's Table I and write its manifest."""
    with user_errors():
        try:
            chosen = tuple(int(d) for d in datasets.split(","))
        except ValueError:
            raise ConfigError(
                f"datasets must be a comma-separated list of 1, 2, 3, not {datasets!r}"
            ) from None
        spec = CohortSpec.preset(preset, datasets=chosen, subjects_per_dataset=subjects)
        with count_bar("simulating sessions") as progress:
            manifest = simulate_cohort(
                out,
                spec=spec,
                seed=seed,
                frame_size=parse_frame_size(frame_size),
                corruptions=CorruptionRates.preset(corruptions),
                workers=workers,
                progress=progress,
                family=None if family is None else get_family(family),
            )
    console.print(f"wrote {SIMULATED} cohort {manifest} (family {family or 'none'})")

"""`spinefuse simulate session|cohort`: simulated scans with known truth (clearly labelled as simulated)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from spinefuse.errors import ConfigError
from spinefuse.protocol import OPTIMAL_SPEED_MM_S, optimal_setpoint_n
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse.sim.corruptions import CorruptionRates
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.families import Family, draw_session_config, get_family, list_families, session_rng
from spinefuse.sim.session import SimulationConfig, simulate_session

from .common import console, progress_bar, user_errors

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


def _family(name: str | None) -> Family:
    try:
        return get_family(name or "paper")
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def parse_frame_size(text: str) -> tuple[int, int]:
    """'800x600' → (800, 600)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"frame size must look like 800x600, not {text!r}") from None
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise ConfigError(f"frame size {width}x{height} is outside 16..4096 px")
    return width, height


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
        if sex not in (None, "female", "male"):
            raise ConfigError(f"sex must be 'female' or 'male', not {sex!r}")
        if not speed > 0 or (setpoint is not None and not setpoint > 0):
            raise ConfigError("--speed and --setpoint must be positive (mm/s, N)")
        if bmi is not None and not 15.0 <= bmi <= 45.0:
            raise ConfigError(f"--bmi {bmi:g} is outside the simulator's range 15-45 kg/m²")
        if muscularity is not None and not 0.0 <= muscularity <= 1.0:
            raise ConfigError(f"--muscularity must lie in [0, 1], not {muscularity:g}")
        fam = _family(family)
        subject = sample_subject(
            np.random.default_rng(seed),
            subject_id,
            bmi=bmi,
            sex=sex,
            muscularity=muscularity,
            ranges=fam.anatomy,
        )
        force = setpoint if setpoint is not None else optimal_setpoint_n(subject.bmi)
        config = SimulationConfig(
            protocol=ScanProtocol(force_setpoint_n=force, speed_mm_s=speed),
            corruptions=CorruptionRates.preset(corruptions),
            frame_size=parse_frame_size(frame_size),
        )
        config = draw_session_config(fam, subject, config, session_rng(seed))
        with progress_bar() as bar:
            task = bar.add_task("simulating frames", total=None)
            result = simulate_session(
                subject,
                out,
                config=config,
                seed=seed,
                progress=lambda done, total: bar.update(task, completed=done, total=total),
            )
    console.print(
        f"wrote {result.path}: SIMULATED subject {subject.subject_id} (BMI {subject.bmi}, "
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
        if preset != "paper":
            raise ConfigError(f"unknown cohort preset {preset!r} (available: paper)")
        try:
            chosen = tuple(int(d) for d in datasets.split(","))
        except ValueError:
            raise ConfigError(
                f"datasets must be a comma-separated list of 1, 2, 3, not {datasets!r}"
            ) from None
        if subjects is not None and subjects < 1:
            raise ConfigError("--subjects must be at least 1")
        spec = CohortSpec(
            datasets=chosen, subjects=None if subjects is None else dict.fromkeys(chosen, subjects)
        )
        with progress_bar() as bar:
            task = bar.add_task("simulating sessions", total=None)
            manifest = simulate_cohort(
                out,
                spec=spec,
                seed=seed,
                frame_size=parse_frame_size(frame_size),
                corruptions=CorruptionRates.preset(corruptions),
                workers=workers,
                progress=lambda done, total: bar.update(task, completed=done, total=total),
                family=None if family is None else _family(family),
            )
    console.print(f"wrote SIMULATED cohort {manifest} (family {family or 'none'})")

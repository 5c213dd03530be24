"""`spinefuse capture`: record a new session with a robot (or the simulated one) under the safety limits."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from spinefuse.checks import parse_frame_size
from spinefuse.errors import ConfigError
from spinefuse.notice import SIMULATED
from spinefuse.protocol import OPTIMAL_SPEED_MM_S

from .common import console, progress_bar, user_errors
from .simulate import FrameSizeOpt, SeedOpt

if TYPE_CHECKING:
    from spinefuse.robot.protocol import Vec3


def _vector(text: str, option: str) -> Vec3:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{option} must be three comma-separated numbers x,y,z, not {text!r}")
    return (values[0], values[1], values[2])


def capture(
    out: Annotated[
        Path, typer.Option("--out", help="Output MCAP file (written only when the capture completes).")
    ],
    backend: Annotated[
        str,
        typer.Option("--backend", help="'sim' (simulated robot and subject) or 'ros2' (lbr_fri_ros2_stack)."),
    ] = "sim",
    bmi: Annotated[
        float | None,
        typer.Option(
            help="Subject BMI [kg/m²]: picks the set point (10 N below 23, 15 N from 23); sim: drawn."
        ),
    ] = None,
    setpoint: Annotated[
        float | None, typer.Option("--setpoint", help="Force set point [N] (default: from --bmi).")
    ] = None,
    speed: Annotated[float, typer.Option("--speed", help="Scan speed [mm/s].")] = OPTIMAL_SPEED_MM_S,
    length: Annotated[
        float | None, typer.Option("--length", help="Scan length [mm] (sim default: sacrum to past L1).")
    ] = None,
    start: Annotated[
        str | None,
        typer.Option("--start", help="Start position x,y,z [m, robot base] over the sacrum (sim: preset)."),
    ] = None,
    direction: Annotated[
        str | None, typer.Option("--direction", help="Scan direction x,y,z (unit vector, base frame).")
    ] = None,
    max_force: Annotated[float, typer.Option("--max-force", help="Force limit [N]: a hard stop.")] = 25.0,
    max_speed: Annotated[float, typer.Option("--max-speed", help="Speed cap [mm/s]: commands clamp.")] = 50.0,
    frame_size: FrameSizeOpt = "800x600",
    seed: SeedOpt = 0,
    subject_id: Annotated[str | None, typer.Option(help="Subject id for the metadata.")] = None,
    grabber: Annotated[
        str, typer.Option("--grabber", help="ros2: OpenCV frame grabber device index or path.")
    ] = "0",
    target: Annotated[
        str | None,
        typer.Option(
            "--target",
            help="Scan until this level (L5…L1) is found online (or, failing that, by the whole scan's "
            "decode at its end), stop over its centre, turn 90° and record the facet sweep there.",
        ),
    ] = None,
    models: Annotated[
        Path | None, typer.Option("--models", help="With --target: model bundle (default as `analyze`).")
    ] = None,
    sweep_out: Annotated[
        Path | None,
        typer.Option(
            "--sweep-out", help="With --target: the sweep's MCAP (default: <out>-sweep-<level>.mcap)."
        ),
    ] = None,
) -> None:
    """Capture one transverse scan from the sacrum (approach, scan at the set point and speed, write MCAP);
    with --target, the levels are located as the scan runs: it stops once that level is committed (the
    probe has passed it), moves back over its centre, turns 90° and records the paramedian-sagittal facet
    sweep. A target not committed by the scan's end but found by the whole scan's decode there is stopped
    over the same way; one the scan does not reach ends it with the reason (the scan is kept)."""
    # the robot stack (scipy, the simulator) only when a capture runs, not for `spinefuse --help`
    from spinefuse.analyze import default_report_dir
    from spinefuse.fusion.bundle import find_bundle
    from spinefuse.io import open_session
    from spinefuse.robot import SafetyLimits, run_capture
    from spinefuse.robot.setup import CaptureSetup, default_sweep_path, open_capture_backend, setup_protocol
    from spinefuse.robot.target import TargetResult, capture_at_level

    with user_errors():
        setup = CaptureSetup(
            backend=backend,
            bmi=bmi,
            setpoint_n=setpoint,
            speed_mm_s=speed,
            length_mm=length,
            start_m=_vector(start, "--start") if start else None,
            direction=_vector(direction, "--direction") if direction else None,
            frame_size=parse_frame_size(frame_size),
            seed=seed,
            grabber=int(grabber) if grabber.isdigit() else grabber,
            target=target,
        )
        target = setup.target
        robot, sim = open_capture_backend(setup)
        try:
            protocol = setup_protocol(setup, sim)
            limits = SafetyLimits(max_force_n=max_force, max_speed_mm_s=max_speed)
            with progress_bar() as bar:
                task = bar.add_task("scanning (mm)", total=protocol.length_mm)

                def on_progress(stage: str, done: float, total: float) -> None:
                    bar.update(task, description=f"{stage} (mm)", completed=round(done), total=round(total))

                result: TargetResult | None = None
                if target is None:
                    path = run_capture(
                        robot,
                        protocol,
                        limits,
                        out,
                        subject_id=subject_id,
                        progress=lambda done, total: on_progress("scanning", done, total),
                    )
                else:
                    result = capture_at_level(
                        robot,
                        protocol,
                        limits,
                        out,
                        sweep_out or default_sweep_path(out, target),
                        find_bundle(models).path,
                        target,
                        report_dir=default_report_dir(out),
                        subject_id=subject_id,
                        progress=on_progress,
                    )
                    path = result.scan_path
        finally:
            robot.close()
        session = open_session(path)
    meta = session.metadata
    what = f"{SIMULATED} capture" if meta.get("simulated") else "capture"
    levels = len(session.labels.levels) if session.labels is not None else 0
    n_frames = len(session.frames) if session.frames is not None else 0
    console.print(
        f"wrote {path}: {what} of subject {meta['subject_id']}"
        + (f" (BMI {meta['bmi']:g})" if "bmi" in meta else "")
        + f", {meta['force_setpoint_n']:g} N, {meta['speed_mm_s']:g} mm/s, {session.duration_s:.1f} s, "
        f"{n_frames} frames" + (f", {levels} labelled levels" if session.labels is not None else "")
    )
    if result is not None:
        x, y, z = (1e3 * v for v in result.position_base_m)
        error = result.stop_error_mm
        truth = (
            f" ({error:+.1f} mm from its labelled centre, {SIMULATED} truth)"
            if error is not None and meta.get("simulated")
            else ""
        )
        how = "online" if result.outcome == "found" else "by the whole scan's decode at its end"
        console.print(
            f"{result.level} committed {how} by {result.method} at {result.centre_mm:.1f} mm along the scan "
            f"(confidence {result.confidence:.2f}); the scan stopped at {result.scan_end_mm:.1f} mm and the "
            f"probe moved back over the centre to {result.stopped_mm:.1f} mm{truth}; swept there (base "
            f"{x:.1f}, {y:.1f}, {z:.1f} mm): {result.sweep_path}; scan report in {result.report_dir}",
            markup=False,
        )

"""`spinefuse replay`: stream a recording at its acquisition rate through the online pipeline."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import (
    BackendOpt,
    ForceConventionOpt,
    ModelsOpt,
    PrecisionOpt,
    StrideOpt,
    console,
    print_json,
    progress_bar,
    user_errors,
)


def replay(
    recording: Annotated[Path, typer.Argument(help="Recording with frames (any format `inspect` reads).")],
    rate: Annotated[float, typer.Option(help="Playback speed: 1 = acquisition rate, 0 = no waiting.")] = 1.0,
    models: ModelsOpt = None,
    update_every: Annotated[float, typer.Option(help="Online estimate every this many seconds [s].")] = 0.25,
    stride: StrideOpt = 3,
    backend: BackendOpt = "auto",
    precision: PrecisionOpt = "fp32",
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    force_convention: ForceConventionOpt = "auto",
) -> None:
    """Replay at acquisition rate with causal, incremental processing: levels committed once the probe has
    passed them (never renamed), latency, keeping up, and the final result vs offline."""
    from spinefuse.analyze import AnalyzeOptions
    from spinefuse.checks import check_option
    from spinefuse.fusion.bundle import load_default_bundle
    from spinefuse.models.backends import PRECISIONS
    from spinefuse.models.scoring_config import ScoringConfig
    from spinefuse.replay import FINAL_TOLERANCE_MM, ReplayOptions, replay_session
    from spinefuse.signals.convention import check_choice

    with user_errors():
        chosen_precision = check_option("--precision", precision, PRECISIONS)
        options = ReplayOptions(
            rate=rate,
            update_every_s=update_every,
            analyze=AnalyzeOptions(
                scoring=ScoringConfig(stride=stride, backend=backend, precision=chosen_precision),
                reliance=False,
                force_convention=check_choice(force_convention, "--force-convention"),
            ),
        )
        bundle = load_default_bundle(models)
        with progress_bar() as bar:
            task = bar.add_task("replaying frames", total=None)
            result = replay_session(
                recording,
                bundle,
                options,
                progress=lambda done, total: bar.update(task, completed=done, total=total),
            )
    if json_out:
        print_json(result.to_dict())
        return
    lat = result.latency_summary()
    for u in result.updates:
        found = ", ".join(
            f"{c.level} {c.start_mm:.0f}-{c.end_mm:.0f} mm ({c.confidence:.2f})" for c in u.committed
        ) or (u.note or "no level committed yet")
        probe = f"probe {u.probe_mm:.0f} mm" if u.probe_mm is not None else "probe unknown"
        pending = f"; next {u.pending}" if u.pending else ""
        if u.fallback:
            pending += f"; fusion by {u.fallback} only"
        console.print(
            f"t = {u.t_s:5.1f} s ({probe}, {u.compute_s * 1e3:.0f} ms): {found}{pending}", markup=False
        )
    if lat["p50_ms"] is not None:
        console.print(
            f"frame latency p50 {lat['p50_ms']:.1f} ms, p95 {lat['p95_ms']:.1f} ms, "
            f"max {lat['max_ms']:.1f} ms over {result.frame_latency_ms.size} scored frames"
        )
    console.print(
        f"compute {result.busy_s:.1f} s for {result.duration_s:.1f} s of stream: "
        + ("keeps up" if result.keeps_up else "does NOT keep up")
        + f" at acquisition rate (wall {result.wall_s:.1f} s at rate {result.rate:g})"
    )
    worst = result.max_centre_difference_mm
    console.print(
        "final online result "
        + ("equals" if result.agrees_with_offline else "DIFFERS from")
        + f" offline analyze (same levels: {result.same_levels}; largest centre difference "
        + (f"{worst:.3f} mm" if worst is not None else "—")
        + f"; tolerance {FINAL_TOLERANCE_MM:g} mm)"
    )
    offline = result.offline_method
    same, worst = result.stream_difference()
    console.print(
        "the last update's streamed levels "
        + ("equal" if result.stream_agrees_with_offline else "DIFFER from")
        + f" the levels analyze acts on ({offline.name if offline else 'no method ran'}; "
        + f"same levels: {same}; largest centre difference "
        + (f"{worst:.3f} mm" if worst is not None else "—")
        + ")"
        + (
            "; the image region of the whole stream differed from the online one"
            if result.region_rescored
            else ""
        ),
        markup=False,
    )

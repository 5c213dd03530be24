"""What the level localisers name on signals with no vertebral pattern, with the signal check not acted on.

Takes one SIMULATED session (the 'paper' family, for its grid, pose and labels only) and replaces its force
and ultrasound signals by noise through the default `spatial` filter chains (`signals.nulls.spatial_chains`;
the ultrasound put around 0.5 in [0, 1]), then runs every localiser of the bundle as `analyze` would without
the signal check. Counts the levels each method reports (confidence ≥ the abstention threshold) and their
confidences: what the check protects against.

Writes `examples/results/localisers_on_noise.md` (and prints it).

    .venv/bin/python examples/localisers_on_noise.py [--models DIR] [--draws 40] [--seed 0] [--out PATH]
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from spinefuse.analyze import locate_levels
from spinefuse.fsutil import write_atomic
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import open_session
from spinefuse.signals.nulls import spatial_chains
from spinefuse.signals.session import session_signals
from spinefuse.studies.provenance import provenance
from spinefuse.studies.unseen.run import optimal_plans

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--models", type=Path, default=Path("spinefuse/models/default_bundle"))
    parser.add_argument("--draws", type=int, default=40, help="noise sessions")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "examples" / "results" / "localisers_on_noise.md")
    args = parser.parse_args(argv)
    from spinefuse.sim.cohort import run_plan
    from spinefuse.sim.session import SimulationConfig

    bundle = load_bundle(args.models)
    rng = np.random.default_rng(args.seed)
    force_chain, us_chain = spatial_chains(bundle.settings.step_mm)
    found: dict[str, list[int]] = {}
    confidences: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        plan = optimal_plans("paper", 1000 + args.seed, 1)[0]
        run_plan(plan, Path(tmp), SimulationConfig(frame_size=(128, 96)), None)
        session = open_session(Path(tmp) / plan.relative_path)
        signals = session_signals(session, bundle.frame_model, bundle.settings)
        assert signals.force is not None and signals.us is not None
        n = signals.grid.n
        for _ in range(args.draws):
            f = force_chain.apply(rng.standard_normal(n))
            u = us_chain.apply(rng.standard_normal(n))
            u = np.clip(0.5 + 0.25 * u / np.std(u), 0.0, 1.0)
            noisy = replace(
                signals,
                force=replace(signals.force, values=np.where(signals.force.valid, f, np.nan)),
                us=replace(signals.us, values=np.where(signals.us.valid, u, np.nan)),
            )
            for method in locate_levels(session, noisy, bundle, "noise", reliance=False).values():
                found.setdefault(method.name, []).append(len(method.found))
                confidences.setdefault(method.name, []).extend(lv.confidence for lv in method.levels)
    lines = [
        "# Level localisers on noise (SIMULATED grid, noise signals)",
        "",
        provenance(
            f"python examples/localisers_on_noise.py --draws {args.draws} --seed {args.seed}",
            bundle=args.models.resolve().relative_to(ROOT)
            if args.models.resolve().is_relative_to(ROOT)
            else args.models,
        )
        .markdown()
        .rstrip("\n"),
        "",
        f"{args.draws} draws of noise through the spatial chains on the grid of one paper-family session "
        f"({n} samples); the signal check not acted on. A level is reported when its calibrated confidence "
        "reaches the abstention threshold (0.5).",
        "",
        "| method | levels reported per draw (of 5) | draws with any level | confidence median "
        "| confidence max |",
        "|---|---|---|---|---|",
    ]
    for name, counts in found.items():
        c = np.array(confidences[name]) if confidences[name] else np.array([np.nan])
        lines.append(
            f"| {name} | {np.mean(counts):.2f} | {np.mean(np.array(counts) > 0):.2f} | {np.median(c):.2f} | "
            f"{np.max(c):.2f} |"
        )
    text = "\n".join(lines) + "\n"
    write_atomic(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

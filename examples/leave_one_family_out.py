"""Leave one randomisation family out: train on all the others, test on the one never seen (SIMULATED).

    python examples/leave_one_family_out.py --out lofo/ [--families invivo,phantom,...] [--subjects 5]
        [--fusion-epochs 40] [--results examples/results/leave_one_family_out_simulated.md]

Each family of `spinefuse.sim` (`list_families()`) gets its own simulated Dataset-2-like cohort (the default
recipe's protocol: 10 and 15 N, 20 mm/s; corruptions on; subject-level splits). For each held-out family the
default recipe (`spinefuse.train.default.train_models`: the compact frame CNN and the force-only, US-only and
fusion MS-TCNs, epochs chosen on the validation subjects of the training families) trains on the train and
validation subjects of every other family and is tested on every session of the held-out family. Beside it
("in family"), the same recipe trained on all families, scored on the held-out family's own test subjects.
The results are laid out as the paper's Table IV (correct levels, distance mean ± std) per held-out family,
with fusion compared to each single modality per level (`spinefuse.evaluate.compare`: exact sign test and a
bootstrap interval over subjects); every conclusion is computed from the numbers.

Nothing here is tuned: the families, recipe and settings are the project's defaults.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from spinefuse.evaluate.compare import CompareConfig, fusion_claim
from spinefuse.evaluate.levels import METHOD_NAMES, table_iv
from spinefuse.fusion.sequence import VARIANTS
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse.train.default import DefaultModelsConfig, TrainedModels, score_models, train_models
from spinefuse.train.fusion_study import comparison_caption


def _families(wanted: str | None) -> list[str]:
    from spinefuse.sim import list_families

    known = list(list_families())
    if not wanted:
        return known
    names = [n.strip() for n in wanted.split(",") if n.strip()]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise SystemExit(f"unknown families {unknown} (known: {known})")
    return names


def _cohort(out: Path, family: str, config: DefaultModelsConfig, subjects: int) -> Path:
    manifest = out / "cohorts" / family / "cohort.manifest.json"
    if manifest.is_file():
        return manifest
    spec = CohortSpec(
        datasets=(2,), subjects={2: subjects}, setpoints_n=config.setpoints_n, speeds_mm_s=config.speeds_mm_s
    )
    return simulate_cohort(
        manifest.parent, spec=spec, seed=config.seed, frame_size=config.frame_size, family=family
    )


def _finished(work: Path, test: Path, config: DefaultModelsConfig) -> TrainedModels | None:
    """The models of a run that finished before (the recipe is deterministic for its seed), scored again on
    the held-out family; None when the run did not finish."""
    cnn = work / "frame_cnn.safetensors"
    localisers = {v: work / f"{v}.safetensors" for v in VARIANTS}
    if not cnn.is_file() or not all(p.is_file() for p in localisers.values()):
        return None
    trained = TrainedModels(cnn, localisers, {}, {}, {}, {}, {})
    scored = score_models(trained, [test], config)
    return replace(
        trained, held_out=scored.held_out, test_scores=scored.test_scores, test_subjects=scored.test_subjects
    )


def _section(
    title: str, trained: TrainedModels, compare: CompareConfig, frames_of: str = "the held-out family's"
) -> list[str]:
    rows = {METHOD_NAMES[v]: trained.test_scores[v] for v in ("force", "us", "fusion")}
    pairs, conclusion = fusion_claim(rows, subjects=trained.test_subjects, config=compare)
    return [
        f"### {title}\n",
        f"Frame CNN accuracy on {frames_of} test frames: {trained.held_out['frame_cnn_accuracy']:.3f} "
        f"(n = {trained.held_out['frame_cnn_frames']}).\n",
        table_iv(rows).to_markdown(),
        f"\n{conclusion}\n",
        *[f"- {p.sentence()}" for p in pairs],
        "",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--families", default=None, help="comma-separated (default: every family)")
    parser.add_argument("--subjects", type=int, default=3, help="subjects per family (the recipe's 3)")
    parser.add_argument("--fusion-epochs", type=int, default=None)
    parser.add_argument(
        "--hold-out", default=None, help="comma-separated families to hold out in turn (default: each family)"
    )
    parser.add_argument(
        "--no-in-family", action="store_true", help="skip the run on all families (the in-family comparison)"
    )
    parser.add_argument(
        "--results", type=Path, default=Path("examples/results/leave_one_family_out_simulated.md")
    )
    args = parser.parse_args()
    config = DefaultModelsConfig()
    if args.fusion_epochs:
        config = replace(config, fusion_epochs=args.fusion_epochs)
    families = _families(args.families)
    if len(families) < 2:
        raise SystemExit("leave-one-family-out needs at least 2 families")
    manifests = {f: _cohort(args.out, f, config, args.subjects) for f in families}
    compare = CompareConfig(unit="subject", seed=0)
    lines = [
        "# Leave one randomisation family out (SIMULATED)\n",
        "**SIMULATED**: every session comes from spinefuse.sim; these numbers measure how the recipe "
        "generalises from some simulated families to another, not how it does on people.\n",
        f"Families: {', '.join(families)}; {args.subjects} subjects each (10 and 15 N, 20 mm/s); recipe "
        f"{config.cnn.architecture} at {config.cnn.input_size[0]}×{config.cnn.input_size[1]} px, "
        f"{config.cnn.epochs} CNN epochs, {config.fusion_epochs} localiser epochs, seed {config.seed}. "
        f"Command: `python examples/leave_one_family_out.py --out <folder> --subjects {args.subjects}"
        + (f" --hold-out {args.hold_out}" if args.hold_out else "")
        + (f" --fusion-epochs {args.fusion_epochs}" if args.fusion_epochs else "")
        + "`.\n",
        comparison_caption(compare) + "\n",
    ]
    doc: dict[str, Any] = {"families": families, "config": config.to_dict(), "held_out": {}}
    held_out: dict[str, list[str]] = {}

    def write(extra: dict[str, list[str]] | None = None) -> None:
        body = list(lines)
        for family, section in held_out.items():
            body += [f"## Held out: {family}\n", *section, *(extra or {}).get(family, [])]
        args.results.parent.mkdir(parents=True, exist_ok=True)
        args.results.write_text("\n".join(body) + "\n")
        (args.out / "lofo.json").write_text(json.dumps(doc, indent=2, default=str) + "\n")
        print("\n".join(body), flush=True)

    # the held-out runs first: a study stopped early still reports every family it finished
    for held in _families(args.hold_out) if args.hold_out else families:
        others = [manifests[f] for f in families if f != held]
        work = args.out / "runs" / f"without-{held}"
        trained = _finished(work, manifests[held], config) or train_models(
            others, work, config, test_manifests=[manifests[held]]
        )
        held_out[held] = _section(f"Trained without {held}, tested on all of {held}", trained, compare)
        doc["held_out"][held] = trained.held_out
        write()
    if args.no_in_family:
        return
    all_trained = train_models(list(manifests.values()), args.out / "runs" / "all", config)
    in_family_sections: dict[str, list[str]] = {}
    for held in families:
        # session ids carry their cohort's folder name, which is the family's
        in_family = {s for s in all_trained.test_subjects if s.startswith(f"{held}/")}
        if not in_family:
            continue
        subset = replace(
            all_trained,
            test_scores={
                v: [s for s in per if s.session in in_family] for v, per in all_trained.test_scores.items()
            },
            test_subjects={k: v for k, v in all_trained.test_subjects.items() if k in in_family},
        )
        in_family_sections[held] = _section(
            f"In family: trained on all families, {held}'s test subjects", subset, compare, "every family's"
        )
    doc["in_family"] = all_trained.held_out
    write(in_family_sections)


if __name__ == "__main__":
    main()

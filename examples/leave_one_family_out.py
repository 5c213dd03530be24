"""Leave one randomisation family out: train on all the others, test on the one never seen (SIMULATED).

    python examples/leave_one_family_out.py --out lofo/ [--families invivo,phantom,...] [--subjects 5]
        [--fusion-epochs 40] [--seed 0] [--results examples/results/leave_one_family_out_simulated.md]

Each family of `spinefuse.sim` (`list_families()`) gets its own simulated Dataset-2-like cohort (the default
recipe's protocol: 10 and 15 N, 20 mm/s; corruptions on; subject-level splits). For each held-out family the
default recipe (`spinefuse.train.default.train_models`: the compact frame CNN and the force-only, US-only and
fusion MS-TCNs, epochs chosen on the validation subjects of the training families) trains on the train and
validation subjects of every other family and is tested on every session of the held-out family. Beside it
("in family"), the same recipe trained on all families, scored on the held-out family's own test subjects.
The results are laid out as the paper's Table IV (correct levels, distance mean ± std) per held-out family,
with fusion compared to each single modality over the test subjects (`spinefuse.evaluate.compare`: exact
sign-flip permutation test of the per-subject differences, the sign test over subjects, a bootstrap interval
resampling subjects; fewer than 5 test subjects give "insufficient data"). Every comparison of the study
(each family's fusion against force and against US, held out and in family) is Holm-adjusted together, over
the number of comparisons planned, so a report written while the study runs is already adjusted for all of
them; every conclusion is computed from the numbers.

Cohorts (`cohorts/<family>/`) and the finished models of each held-out run (`runs/without-<family>/`) are
reused only when their cache key (`*.cache-key.json` beside them: SHA-256 of the family, subjects, seed,
frame size, protocol and recipe, and for models the keys of the cohorts trained on) matches; otherwise
they are made again.

Nothing here is tuned: the families, recipe and settings are the project's defaults.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

from spinefuse import __version__
from spinefuse.evaluate.compare import CompareConfig, PairedComparison, adjust_claims, fusion_claim
from spinefuse.evaluate.levels import table_iv
from spinefuse.fsutil import CacheStamp, cached
from spinefuse.levels.scheme import METHOD_NAMES, TRUSTED_FIRST
from spinefuse.studies.fusion import comparison_caption
from spinefuse.studies.provenance import provenance
from spinefuse.train.default import (
    DESIGN_FILE,
    DROPOUT_CHECKPOINT,
    DefaultModelsConfig,
    TrainedModels,
    recipe_cohort,
    refit_design,
    score_models,
    train_models,
)
from spinefuse.train.heldout import InputRemoved, removed_table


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


def _cohort_parts(family: str, config: DefaultModelsConfig, subjects: int) -> dict[str, Any]:
    """What a family's cohort is made from (its cache key)."""
    from spinefuse.sim import get_family

    return {
        "what": "leave-one-family-out cohort (dataset 2)",
        "family": get_family(family).describe(),
        "subjects": subjects,
        "seed": config.seed,
        "frame_size": config.frame_size,
        "setpoints_n": config.setpoints_n,
        "speeds_mm_s": config.speeds_mm_s,
        "corruptions": "paper",
        "spinefuse": __version__,
    }


def _cohort(
    out: Path, family: str, config: DefaultModelsConfig, subjects: int, folder: str = "cohorts"
) -> tuple[Path, str]:
    """The family's cohort manifest, simulated unless one made from the same parts is there, and its key."""
    manifest = out / folder / family / "cohort.manifest.json"
    stamp = CacheStamp(manifest, _cohort_parts(family, config, subjects))
    simulate = partial(recipe_cohort, config, family, subjects, manifest.parent)
    return cached(stamp, simulate, lambda: manifest, what=f"cohort of {family}"), stamp.key


def _models_stamp(work: Path, config: DefaultModelsConfig, cohorts: dict[str, str]) -> CacheStamp:
    """The cache key of a run's models: the recipe and the keys of the cohorts it trained on."""
    parts = {
        "what": "leave-one-family-out models",
        "recipe": config.to_dict(),
        "trained_on": cohorts,
        "spinefuse": __version__,
    }
    needs = (
        work / "frame_cnn.safetensors",
        *(work / f"{v}.safetensors" for v in TRUSTED_FIRST),
        work / f"{DROPOUT_CHECKPOINT}.safetensors",
        work / DESIGN_FILE,
    )
    return CacheStamp(work, parts, needs)


def _rescored(work: Path, test: Path, config: DefaultModelsConfig, trained_on: list[Path]) -> TrainedModels:
    """The models of a run that finished before (the recipe is deterministic for its seed), their fusion
    design chosen again on the validation subjects of `trained_on`, scored again on the held-out family."""
    design = refit_design(work, trained_on, config)
    trained = TrainedModels(
        work / "frame_cnn.safetensors",
        {v: work / f"{v}.safetensors" for v in TRUSTED_FIRST},
        {},
        {},
        {},
        {},
        {},
        design=design,
    )
    scored = score_models(trained, [test], config)
    return replace(
        trained,
        held_out=scored.held_out,
        test_scores=scored.test_scores,
        test_subjects=scored.test_subjects,
        design_scores=scored.design_scores,
        removed=scored.removed,
    )


def _rows(trained: TrainedModels) -> dict[str, Any]:
    """Table IV's rows: force, US and fusion by the design validation chose, then fusion by every design
    (the paper's early fusion is `fusion (early)`)."""
    rows = {METHOD_NAMES[v]: trained.test_scores[v] for v in ("force", "us", "fusion")}
    for name, scores in trained.design_scores.items():
        rows[f"{METHOD_NAMES['fusion']} ({name})"] = scores
    return rows


def _pooled(runs: list[TrainedModels]) -> TrainedModels:
    """The test sessions of several held-out runs as one (session and subject ids already carry their
    family's folder, so no two families share one)."""
    first = runs[0]
    removed = {m: InputRemoved.merged([r.removed[m] for r in runs]) for m in first.removed}
    frames = sum(r.held_out["frame_cnn_frames"] for r in runs)
    accuracy = sum(r.held_out["frame_cnn_accuracy"] * r.held_out["frame_cnn_frames"] for r in runs) / frames
    return replace(
        first,
        held_out={
            "frame_cnn_accuracy": accuracy,
            "frame_cnn_frames": frames,
            "designs_chosen": "each run's own ("
            + ", ".join(f"`{r.design.name}`" for r in runs)
            + " in the order of the sections below)",
        },
        test_scores={v: [s for r in runs for s in r.test_scores[v]] for v in first.test_scores},
        test_subjects={k: v for r in runs for k, v in r.test_subjects.items()},
        design_scores={d: [s for r in runs for s in r.design_scores.get(d, [])] for d in first.design_scores},
        removed=removed,
    )


def _removed_table(trained: TrainedModels) -> list[str]:
    """Fusion against the remaining modality's localiser with one input taken out of every test recording."""
    if not trained.removed:
        return []
    header = "One input taken out of every test recording (as a recording without that stream is analysed):\n"
    return [header, *removed_table(trained.removed), ""]


def _claim(trained: TrainedModels, compare: CompareConfig) -> list[PairedComparison]:
    """Fusion against force and against US, not yet adjusted (the study adjusts them all together)."""
    return fusion_claim(_rows(trained), subjects=trained.test_subjects, config=compare, adjust=False)[0]


def _section(
    title: str,
    trained: TrainedModels,
    pairs: list[PairedComparison],
    conclusion: str,
    frames_of: str = "the held-out family's",
) -> list[str]:
    return [
        f"### {title}\n",
        f"Frame CNN accuracy on {frames_of} test frames: {trained.held_out['frame_cnn_accuracy']:.3f} "
        f"(n = {trained.held_out['frame_cnn_frames']}).\n",
        table_iv(_rows(trained)).to_markdown(),
        f"\nFusion (top row) is the design chosen on validation: "
        f"{trained.held_out.get('designs_chosen') or '`' + trained.design.name + '`'}.\n",
        *_removed_table(trained),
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
    parser.add_argument(
        "--test-subjects",
        type=int,
        default=None,
        help="subjects of the held-out family's test cohort (default: --subjects; its own cohort otherwise)",
    )
    parser.add_argument("--fusion-epochs", type=int, default=None)
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the recipe's seed (cohorts, initialisations, shuffles; default: the recipe's 0): a replicate",
    )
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
    logging.basicConfig(format="%(message)s")
    logging.getLogger("spinefuse.cache").setLevel(logging.INFO)  # which caches are reused or made again
    config = DefaultModelsConfig()
    if args.fusion_epochs:
        config = replace(config, fusion_epochs=args.fusion_epochs)
    if args.seed is not None:
        config = replace(config, seed=args.seed)
    families = _families(args.families)
    if len(families) < 2:
        raise SystemExit("leave-one-family-out needs at least 2 families")
    cohorts = {f: _cohort(args.out, f, config, args.subjects) for f in families}
    manifests = {f: path for f, (path, _) in cohorts.items()}
    compare = CompareConfig(seed=0)
    held_families = _families(args.hold_out) if args.hold_out else families
    test_subjects = args.test_subjects or args.subjects
    tests = {
        f: manifests[f]
        if test_subjects == args.subjects
        else _cohort(args.out, f, config, test_subjects, "test-cohorts")[0]
        for f in held_families
    }
    command = "python examples/leave_one_family_out.py " + shlex.join(sys.argv[1:])
    # the Holm family: fusion against force and US for every held-out run and every in-family subset
    pooled = 1 if len(held_families) > 1 else 0
    planned = 2 * (len(held_families) + pooled + (0 if args.no_in_family else len(families)))
    lines = [
        "# Leave one randomisation family out (SIMULATED)\n",
        provenance(command).markdown(),
        "**SIMULATED**: every session comes from spinefuse.sim; these numbers measure how the recipe "
        "generalises from some simulated families to another, not how it does on people.\n",
        f"Families: {', '.join(families)}; {args.subjects} subjects each to train on (10 and 15 N, 20 mm/s), "
        f"{test_subjects} subjects of the held-out family to test on"
        + (" (a cohort of their own, simulated with the same seed)" if test_subjects != args.subjects else "")
        + f"; recipe {config.cnn.architecture} at {config.cnn.input_size[0]}×{config.cnn.input_size[1]} px, "
        f"{config.cnn.epochs} CNN epochs, {config.fusion_epochs} localiser epochs, seed {config.seed}. "
        "Levels are scored as `spinefuse analyze` gives them (signal check on; abstained levels are not "
        "found).\n",
        comparison_caption(compare)
        + f" Holm family: the {planned} comparisons this study plans (those not yet made count as p = 1).\n",
    ]
    doc: dict[str, Any] = {
        "provenance": provenance(command).to_dict(),
        "families": families,
        "test_subjects": test_subjects,
        "config": config.to_dict(),
        "compare": compare.to_dict() | {"holm_family_size": planned},
        "held_out": {},
        "cohort_keys": {f: key for f, (_, key) in cohorts.items()},
    }
    # (kind, family) -> (title, trained models, unadjusted comparisons, frames_of)
    made: dict[tuple[str, str], tuple[str, TrainedModels, list[PairedComparison], str]] = {}

    def write() -> None:
        held = [v[1] for k, v in made.items() if k[0] == "held_out"]
        if len(held) > 1:  # every held-out family's test sessions together, subjects kept apart by family
            pooled = _pooled(held)
            made[("pooled", "held-out families")] = (
                f"Pooled over the {len(held)} held-out families",
                pooled,
                _claim(pooled, compare),
                "every held-out family's",
            )
        claims = adjust_claims({k: v[2] for k, v in made.items()}, family_size=planned)
        doc["comparisons"] = {
            f"{kind}/{family}": {"conclusion": text, "pairs": [p.to_dict() for p in pairs]}
            for (kind, family), (pairs, text) in claims.items()
        }
        body = list(lines)
        if ("pooled", "held-out families") in made:
            title, trained, _, frames_of = made[("pooled", "held-out families")]
            body += _section(title, trained, *claims[("pooled", "held-out families")], frames_of)
        for (kind, family), (title, trained, _, frames_of) in made.items():
            if kind != "held_out":
                continue
            body += [
                f"## Held out: {family}\n",
                *_section(title, trained, *claims[(kind, family)], frames_of),
            ]
            if ("in_family", family) in made:
                title, trained, _, frames_of = made[("in_family", family)]
                body += _section(title, trained, *claims[("in_family", family)], frames_of)
        args.results.parent.mkdir(parents=True, exist_ok=True)
        args.results.write_text("\n".join(body) + "\n")
        for path in (args.out / "lofo.json", args.results.with_suffix(".json")):  # the JSON beside the report
            path.write_text(json.dumps(doc, indent=2, default=str) + "\n")
        print("\n".join(body), flush=True)

    # the held-out runs first: a study stopped early still reports every family it finished
    for held in held_families:
        others = [manifests[f] for f in families if f != held]
        work = args.out / "runs" / f"without-{held}"
        stamp = _models_stamp(work, config, {f: cohorts[f][1] for f in families if f != held})
        test = tests[held]
        trained = cached(
            stamp,
            partial(train_models, others, work, config, test_manifests=[test]),
            partial(_rescored, work, test, config, others),
            what=f"models trained without {held}",
        )
        made[("held_out", held)] = (
            f"Trained without {held}, tested on all of {held}",
            trained,
            _claim(trained, compare),
            "the held-out family's",
        )
        doc["held_out"][held] = trained.held_out
        write()
    if args.no_in_family:
        return
    all_trained = train_models(list(manifests.values()), args.out / "runs" / "all", config)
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
            design_scores={
                d: [s for s in per if s.session in in_family] for d, per in all_trained.design_scores.items()
            },
            removed={},  # counted over every family's test sessions: not this family's alone
        )
        made[("in_family", held)] = (
            f"In family: trained on all families, {held}'s test subjects",
            subset,
            _claim(subset, compare),
            "every family's",
        )
    doc["in_family"] = all_trained.held_out
    write()


if __name__ == "__main__":
    main()

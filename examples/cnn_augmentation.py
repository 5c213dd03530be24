"""How the default recipe's frame CNN is trained: augmentation, per-frame standardisation, epochs. SIMULATED.

    python examples/cnn_augmentation.py --work DIR [--seeds 0,1] [--subjects 6] \
        [--out examples/results/cnn_augmentation_simulated.md]

Each variant is the default recipe (`spinefuse train default`) with only its frame CNN's training changed,
trained with each seed into WORK/<variant>-s<seed> (a folder holding a bundle is reused). Every bundle is
then run, as `analyze` runs it, on two SIMULATED cohorts of `examples/unseen_families.py`'s kind:

* **validation**: new subjects (cohort seed 2000) of the four training families: what chooses a variant;
* **test**: the eight randomisation families (cohort seed 1000), four of which training never saw: what is
  reported, never what chooses.

Levels are counted correct at IoU > 0.5 with the label; abstained levels are not found.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from spinefuse.errors import SpinefuseError
from spinefuse.fsutil import write_atomic, write_json
from spinefuse.studies.provenance import Provenance, git_commit
from spinefuse.studies.unseen.run import UnseenConfig, run_unseen_study
from spinefuse.train.augment import FrameAugmentation
from spinefuse.train.default import DefaultModelsConfig, train_default_models

TRAINING_FAMILIES = ("paper", "invivo", "phantom", "lowcontrast")
VARIANTS: dict[str, dict[str, object]] = {
    "4 epochs (the earlier recipe)": {"epochs": 4, "lr_step_epochs": 2, "augment": None},
    "4 epochs, standardised": {"epochs": 4, "lr_step_epochs": 2, "augment": None, "standardise": True},
    "4 epochs, augmented": {"epochs": 4, "lr_step_epochs": 2},
    "4 epochs, augmented, standardised": {"epochs": 4, "lr_step_epochs": 2, "standardise": True},
    "8 epochs, augmented": {"epochs": 8, "lr_step_epochs": 4},
    "12 epochs, augmented": {"epochs": 12, "lr_step_epochs": 6},
}
METHODS = ("Force", "US", "Fusion")


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name).strip("-").replace("--", "-")


def _bundle(work: Path, name: str, seed: int, log: logging.Logger) -> Path:
    base = DefaultModelsConfig()
    changes: dict[str, object] = {"augment": FrameAugmentation(), **VARIANTS[name]}
    cnn = replace(base.cnn, seed=seed, threads=1, **changes)  # type: ignore[arg-type]
    out = work / f"{_slug(name)}-s{seed}"
    if not (out / "bundle.json").is_file():
        log.info("training %s, seed %d, into %s", name, seed, out)
        train_default_models(out, replace(base, cnn=cnn, seed=seed))
    return out


def _scores(
    bundle: Path, families: tuple[str, ...], subjects: int, seed: int, work: Path
) -> dict[str, list[int]]:
    """Per family: [force, US, fusion levels correct, labelled levels, US sessions abstained, sessions]."""
    study = run_unseen_study(
        bundle, UnseenConfig(families=families, subjects=subjects, seed=seed), work_dir=work
    ).to_dict()
    out: dict[str, list[int]] = {}
    for family, result in study["families"].items():
        rows = {r["method"]: r for r in result["table_iv"]["rows"]}
        us = result["abstention"]["us"]
        out[family] = [
            *(int(rows[m]["n_correct"]) for m in METHODS),
            int(rows["US"]["n_levels"]),
            int(us["method_abstained_sessions"]),
            int(us["sessions"]),
        ]
    return out


def _total(per_family: dict[str, list[int]], index: int) -> int:
    return sum(v[index] for v in per_family.values())


def _table(results: dict[str, dict[int, dict[str, list[int]]]], seeds: list[int]) -> list[str]:
    families = list(next(iter(next(iter(results.values())).values())))
    head = "| variant | seed | " + " | ".join(families) + " | total force / US / fusion |"
    lines = [head, "|" + "---|" * (len(families) + 3)]
    for name, by_seed in results.items():
        for seed in seeds:
            per = by_seed[seed]
            cells = [f"{v[0]} / {v[1]} / {v[2]} of {v[3]}" for v in per.values()]
            total = f"{_total(per, 0)} / {_total(per, 1)} / {_total(per, 2)} of {_total(per, 3)}"
            lines.append(f"| {name} | {seed} | " + " | ".join(cells) + f" | {total} |")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--work", type=Path, required=True, help="bundles and simulated cohorts (reused)")
    parser.add_argument("--seeds", default="0,1", help="training seeds, comma-separated")
    parser.add_argument("--subjects", type=int, default=6, help="simulated subjects per family and cohort")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("examples/results/cnn_augmentation_simulated.md"),
        help="report (.md)",
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    log = logging.getLogger("cnn_augmentation")
    command = "python examples/cnn_augmentation.py " + shlex.join(sys.argv[1:])
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    validation: dict[str, dict[int, dict[str, list[int]]]] = {}
    test: dict[str, dict[int, dict[str, list[int]]]] = {}
    try:
        for name in VARIANTS:
            for seed in seeds:
                bundle = _bundle(args.work, name, seed, log)
                log.info("scoring %s, seed %d", name, seed)
                validation.setdefault(name, {})[seed] = _scores(
                    bundle, TRAINING_FAMILIES, args.subjects, 2000, args.work / "validation-2000"
                )
                test.setdefault(name, {})[seed] = _scores(
                    bundle, (), args.subjects, 1000, args.work / "test-1000"
                )
    except (SpinefuseError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    chosen = max(
        VARIANTS,
        key=lambda n: sum(_total(validation[n][s], 1) + _total(validation[n][s], 2) for s in seeds),
    )
    provenance = Provenance(command, git_commit(), None, None)
    lines = [
        "# Frame-CNN training of the default recipe: augmentation, standardisation, epochs (SIMULATED)",
        "",
        provenance.markdown().rstrip("\n"),
        "",
        "**SIMULATED**: every session comes from spinefuse.sim; these figures compare training recipes on "
        "simulated appearances, not on people.",
        "",
        "Each variant is `spinefuse train default` with only the frame CNN's training changed (small_resnet, "
        "48×48 px, ≤ 300 frames a class, one training subject per family; torch on 1 thread). "
        f"Augmentation: `train.augment.FrameAugmentation()` ({FrameAugmentation().to_dict()}). Standardised: "
        "each frame to zero mean and unit standard deviation instead of the ImageNet statistics. Cells: "
        "force / US / fusion levels correct (IoU > 0.5, abstained = not found) of the labelled levels, "
        f"{args.subjects} subjects a family, one scan each.",
        "",
        "## Validation: new subjects of the training families (cohort seed 2000) — chooses",
        "",
        *_table(validation, seeds),
        "",
        f"Chosen (most US + fusion levels over the seeds): **{chosen}**.",
        "",
        "## Test: every family (cohort seed 1000; foreign-sensor, fast-scan, grabber and partial-scan never "
        "trained on) — reported only",
        "",
        *_table(test, seeds),
        "",
        "US sessions the signal check abstained on (test), per family: "
        + "; ".join(
            f"{name}, seed {seed}: " + ", ".join(f"{f} {v[4]}/{v[5]}" for f, v in test[name][seed].items())
            for name in (next(iter(VARIANTS)), chosen)
            for seed in seeds
        )
        + ".",
        "",
    ]
    doc = {"provenance": provenance.to_dict(), "validation": validation, "test": test, "chosen": chosen}
    write_json(args.out.with_suffix(".json"), json.loads(json.dumps(doc)))
    print(write_atomic(args.out, "\n".join(lines)).read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())

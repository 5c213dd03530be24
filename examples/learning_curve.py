"""Few labels: US-only and fusion levels found on a held-out family after `train bundle --init` on 1, 2, 3, 5
labelled subjects of that family. SIMULATED data only.

    python examples/learning_curve.py [--families grabber,fast-scan] [--subjects 1,2,3,5] \
        [--test-subjects 3] [--epochs 3] [--fusion-epochs 20] [--seed 1000] [--random-init] \
        [--work DIR] [--out examples/results/learning_curve_simulated.md]

For each family (default: every `spinefuse.sim` family the shipped bundle was not trained on) one
Dataset-2-like cohort is simulated (the default recipe's protocol: each subject scanned at 10 and 15 N,
20 mm/s, frames 128×96; a seed other than the bundle's) with max(subjects) training subjects, one validation
subject and `--test-subjects` test subjects, split by subject and the same for every point of the curve. Each
point trains a bundle with `spinefuse.train.bundle.train_bundle` (`train bundle --init`) from the shipped
bundle (`spinefuse/models/default_bundle`) on the first k training subjects, epochs chosen on the validation
subject, no cross-validation; the test subjects' recordings then go through `analyze` with its defaults
(`train.heldout`, abstained = not found), as bundle.json's held-out scores are made. Row k = 0 is the
shipped bundle itself on the same test recordings. `--random-init` adds the same training from random
weights, to see what the initialisation is worth. Trained bundles are kept under `--work` and reused
(`train bundle` resumes). Writes OUT (.md) and OUT with .json.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spinefuse.errors import SpinefuseError
from spinefuse.fusion.bundle import load_bundle, read_trained_on
from spinefuse.levels.scheme import Method
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.notice import SIMULATED
from spinefuse.sim import list_families
from spinefuse.studies.provenance import provenance
from spinefuse.train.bundle import BundleTrainConfig, train_bundle
from spinefuse.train.cnn import CNNTrainConfig
from spinefuse.train.default import DefaultModelsConfig, recipe_cohort
from spinefuse.train.heldout import SCORED_BY, HeldOutRecording, pipeline_scores, summary

SCORED: tuple[Method, ...] = ("us", "fusion")


@dataclass
class Point:
    """One bundle of the curve: its family, labelled subjects, initialisation and test figures."""

    family: str
    subjects: int
    init: str
    """'shipped bundle (not retrained)', 'shipped bundle' (--init) or 'random'."""
    scores: dict[str, dict[str, Any]] = field(default_factory=dict)
    seconds: float = 0.0

    def cell(self, method: str) -> str:
        s = self.scores[method]
        return f"{s['correct_levels']}/{s['levels']} ({s['abstained_levels']} abstained)"


def _cohort(family: str, n_train: int, n_test: int, seed: int, work: Path) -> tuple[Path, list[str]]:
    """The family's simulated cohort (deterministic for the seed) and its subjects, sorted."""
    recipe = DefaultModelsConfig(seed=seed)
    manifest = recipe_cohort(recipe, family, n_train + 1 + n_test, work / "cohort" / family)
    doc = json.loads(manifest.read_text())
    return manifest, sorted({s["subject_id"] for s in doc["sessions"]})


def _manifest(cohort: Path, splits: dict[str, list[str]], out: Path) -> Path:
    """The cohort's manifest with `splits` and the sessions of those subjects only (absolute paths)."""
    doc = json.loads(cohort.read_text())
    keep = {s for part in splits.values() for s in part}
    doc["sessions"] = [
        s | {"path": str((cohort.parent / s["path"]).resolve())}
        for s in doc["sessions"]
        if s["subject_id"] in keep
    ]
    if "subjects" in doc:
        doc["subjects"] = [s for s in doc["subjects"] if s.get("subject_id") in keep]
    doc["splits"] = splits
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2))
    return out


def _recipe(args: argparse.Namespace, init: str | None) -> BundleTrainConfig:
    """The bundle recipe of every point: the shipped bundle's frame CNN (small_resnet, 48 px)."""
    return BundleTrainConfig(
        cnn=CNNTrainConfig.preset(
            "quick",
            architecture="small_resnet",
            mode="random",
            epochs=args.epochs,
            input_size=(48, 48),
            max_frames_per_class=300,
            seed=args.seed,
        ),
        folds=0,
        fusion_epochs=args.fusion_epochs,
        seed=args.seed,
        init=init,
    )


def run(args: argparse.Namespace) -> list[Point]:
    points: list[Point] = []
    subjects = sorted(args.subjects)
    for family in args.families:
        cohort, names = _cohort(family, max(subjects), args.test_subjects, args.seed, args.work)
        pool, val, tests = names[: max(subjects)], names[max(subjects)], names[max(subjects) + 1 :]
        doc = json.loads(cohort.read_text())
        test_recs = [
            HeldOutRecording((cohort.parent / s["path"]).resolve(), s["session_id"], s["subject_id"])
            for s in doc["sessions"]
            if s["subject_id"] in tests
        ]
        start = time.perf_counter()
        found = pipeline_scores(load_bundle(SHIPPED_BUNDLE), test_recs)
        shipped = Point(family, 0, "shipped bundle (not retrained)")
        shipped.scores = {m: summary(found.decoded[m]) for m in SCORED}
        shipped.seconds = time.perf_counter() - start
        points.append(shipped)
        logging.info("%s: shipped bundle %s", family, {m: shipped.cell(m) for m in SCORED})
        inits = [("shipped bundle", str(SHIPPED_BUNDLE))] + ([("random", None)] if args.random_init else [])
        for k in subjects:
            splits = {"train": pool[:k], "val": [val], "test": tests}
            manifest = _manifest(cohort, splits, args.work / "manifests" / f"{family}-{k}.json")
            for name, init in inits:
                start = time.perf_counter()
                tag = "init" if init else "random"
                bundle_json = train_bundle(
                    manifest, args.work / "bundles" / f"{family}-{k}-{tag}", _recipe(args, init)
                )
                held = read_trained_on(bundle_json)["held_out"]["localisers"]
                point = Point(family, k, name, {m: held[m] for m in SCORED}, time.perf_counter() - start)
                points.append(point)
                logging.info("%s, %d subject(s), %s: %s", family, k, name, {m: point.cell(m) for m in SCORED})
    return points


def report(args: argparse.Namespace, points: list[Point], command: str) -> str:
    header = provenance(command, SHIPPED_BUNDLE)
    n_test = args.test_subjects
    levels = sorted({p.scores["us"]["levels"] for p in points if p.subjects == 0})
    lines = [
        f"# Few labels: levels found on held-out families after `train bundle --init` ({SIMULATED})",
        "",
        header.markdown(),
        f"{SIMULATED}: every session comes from spinefuse.sim; none is a recording of a person.",
        "",
        f"Size of this run: families {', '.join(args.families)}; labelled training subjects "
        f"{', '.join(str(k) for k in sorted(args.subjects))} (+1 validation subject for the epochs); "
        f"{n_test} test subject(s) a family (each scanned at 10 and 15 N: {2 * n_test} recordings, "
        f"{' or '.join(str(n) for n in levels)} labelled levels); frame CNN {args.epochs} epoch(s), "
        f"localisers {args.fusion_epochs} epoch(s), "
        f"no cross-validation; cohort seed {args.seed}. "
        + (
            "A reduced run on a shared 2-core CPU: the issue's curve (1, 2, 3, 5 subjects on every held-out "
            "family) is the same command with the defaults."
            if args.reduced
            else ""
        ),
        "",
        "Each row: a bundle trained from the weights of the shipped bundle (`--init`, or from random weights "
        "where the row says so) on the first k labelled subjects of the family; k = 0 is the shipped bundle "
        f"itself. Scored by {SCORED_BY}. Cells: levels correctly classified / labelled levels "
        "(abstained = not found).",
        "",
        "| family | labelled subjects | initialisation | US-only | fusion | minutes |",
        "|---|---|---|---|---|---|",
    ]
    for p in points:
        lines.append(
            f"| {p.family} | {p.subjects} | {p.init} | {p.cell('us')} | {p.cell('fusion')} | "
            f"{p.seconds / 60:.1f} |"
        )
    lines += [
        "",
        "Minutes: wall time of training and scoring the point on the shared CPU (other jobs ran beside it).",
        "",
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    trained = read_trained_on(SHIPPED_BUNDLE / "bundle.json").get("families", [])
    unseen = [f for f in list_families() if f not in trained]
    parser.add_argument(
        "--families", default=",".join(unseen), help=f"comma-separated (default: {','.join(unseen)})"
    )
    parser.add_argument("--subjects", default="1,2,3,5", help="labelled training subjects of each point")
    parser.add_argument("--test-subjects", type=int, default=3, help="test subjects a family")
    parser.add_argument("--epochs", type=int, default=3, help="frame-CNN epochs")
    parser.add_argument("--fusion-epochs", type=int, default=20, help="epochs of each localiser")
    parser.add_argument("--seed", type=int, default=1000, help="cohort and training seed")
    parser.add_argument(
        "--random-init", action="store_true", help="also train each point from random weights"
    )
    parser.add_argument(
        "--work", type=Path, default=Path("/tmp/spinefuse-learning-curve"), help="work folder"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("examples/results/learning_curve_simulated.md"), help="report (.md)"
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    args.families = [f for f in args.families.split(",") if f]
    args.subjects = [int(v) for v in args.subjects.split(",") if v]
    unknown = [f for f in args.families if f not in list_families()]
    if unknown or not args.families:
        parser.error(f"unknown families {unknown} (known: {', '.join(list_families())})")
    if min(args.subjects, default=0) < 1:
        parser.error("--subjects must be positive")
    args.reduced = (
        set(args.families) != set(unseen)
        or sorted(args.subjects) != [1, 2, 3, 5]
        or args.test_subjects < 3
        or args.epochs < 3
        or args.fusion_epochs < 20
    )
    command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
    try:
        points = run(args)
    except SpinefuseError as exc:
        print(f"Error: {exc}", file=sys.stderr)
        return 1
    text = report(args, points, command)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    doc = {
        "provenance": provenance(command, SHIPPED_BUNDLE).to_dict(),
        "simulated": True,
        "size": {
            "families": args.families,
            "subjects": args.subjects,
            "test_subjects": args.test_subjects,
            "epochs": args.epochs,
            "fusion_epochs": args.fusion_epochs,
            "seed": args.seed,
            "reduced": args.reduced,
        },
        "points": [p.__dict__ for p in points],
    }
    args.out.with_suffix(".json").write_text(json.dumps(doc, indent=2, default=str))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

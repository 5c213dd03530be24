"""A model bundle on randomisation families its training never used, in the paper's Table IV layout.
SIMULATED data only.

    python examples/unseen_families.py --models /tmp/models [--families invivo,phantom] [--subjects 3] \
        [--seed 1000] [--frame-size 128x96] [--out examples/results/unseen_families_simulated.md]

Without `--models`, the default bundle is trained first (`spinefuse train default --out DIR`, the paper-like
simulator only; a few minutes) into `--train-into` (default: a folder beside the report's work files).
For each family of `spinefuse.sim` a held-out cohort is simulated (Dataset-2-like, one scan per subject at
the paper's optimal parameters, frames 128×96, a seed other than the training's), every session is analysed
with the bundle, and the report gives per family force / US / fusion levels correctly classified (IoU > 0.5)
and distance mean ± std [mm], what each method abstained on or reported with low confidence (where the
analysis carries it; 'n/a' otherwise), the force convention decided against the simulated sensor's, and
findings computed from the numbers (`spinefuse.studies.unseen`). Writes OUT (.md) and OUT with .json.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import time
from pathlib import Path

from spinefuse.errors import SpinefuseError
from spinefuse.sim import list_families
from spinefuse.studies.unseen.report import write_study
from spinefuse.studies.unseen.run import UnseenConfig, run_unseen_study


def frame_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"frame size must be WIDTHxHEIGHT, e.g. 128x96; got {text!r}"
        ) from None
    return w, h


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--models", type=Path, help="bundle folder; default: train the default bundle first")
    parser.add_argument("--train-into", type=Path, help="where to train the default bundle without --models")
    parser.add_argument(
        "--families", default="", help=f"comma-separated; default all: {','.join(list_families())}"
    )
    parser.add_argument("--subjects", type=int, default=3, help="simulated test subjects per family")
    parser.add_argument("--seed", type=int, default=1000, help="cohort seed (not the bundle's training seed)")
    parser.add_argument("--frame-size", type=frame_size, default=(128, 96), help="WIDTHxHEIGHT [px]")
    parser.add_argument("--low-confidence", type=float, default=0.5, help="confidence below this is low")
    parser.add_argument("--note", default="", help="a line for the report (e.g. which code ran)")
    parser.add_argument("--work", type=Path, help="keep the simulated sessions here (default: temporary)")
    parser.add_argument(
        "--out", type=Path, default=Path("examples/results/unseen_families_simulated.md"), help="report (.md)"
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    log = logging.getLogger("unseen_families")
    command = "python examples/unseen_families.py " + shlex.join(sys.argv[1:])

    try:
        models = args.models
        if models is None:
            from spinefuse.train.default import train_default_models

            models = args.train_into or args.out.with_name(args.out.stem + "-models")
            log.info("training the default bundle into %s (spinefuse train default --out %s)", models, models)
            train_default_models(models)
        config = UnseenConfig(
            families=tuple(f.strip() for f in args.families.split(",") if f.strip()),
            subjects=args.subjects,
            seed=args.seed,
            frame_size=args.frame_size,
            low_confidence=args.low_confidence,
        )
        start = time.perf_counter()
        study = run_unseen_study(
            models,
            config,
            work_dir=args.work,
            progress=lambda stage, done, total: log.info("%s %d/%d", stage, done, total),
            on_family=lambda partial: write_study(partial, args.out, command, args.note),
        )
        md, js = write_study(study, args.out, command, args.note)
    except (SpinefuseError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {md} and {js} in {time.perf_counter() - start:.0f} s")
    print(md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())

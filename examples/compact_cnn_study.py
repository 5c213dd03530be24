"""Which compact frame CNN, at which input size, for the bundle that ships inside the package? (SIMULATED)

    python examples/compact_cnn_study.py --out compact/ [--epochs 4] [--frames 300]

Simulates one Dataset-2-like cohort of the 'paper' family (`--subjects` subjects scanned at the default
recipe's 10 and 15 N, 20 mm/s, corruptions at the 'paper' rates, its frame size), then trains every
candidate architecture × input size with the recipe's CNN settings (random init, Adam, class-balanced
frames; `--epochs` and `--frames` shorten them) and the same seed. Each run keeps the epoch with the best
accuracy on the validation subjects; the candidate chosen is the one with the best validation accuracy among
those whose float16 weights fit `--budget-mb` (ties: the smaller file). Test-subject accuracy is reported
beside it and plays no part in the choice.
Writes examples/results/compact_cnn_simulated.md (or `--results`).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path

from spinefuse.io.manifest import read_manifest
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse.studies.provenance import provenance
from spinefuse.train.cnn import CNNTrainConfig, evaluate_checkpoint, train_model
from spinefuse.train.data import FrameSet, balanced, load_frames
from spinefuse.train.default import DefaultModelsConfig

CANDIDATES = (
    ("small_resnet", 64),
    ("small_resnet", 48),
    ("small_resnet", 96),
    ("mobilenet_v3_small", 64),
)
"""Cheapest first; the table is rewritten after each run, so a stopped study still reports what ran.
ResNet18 (11.2 M parameters: 45 MB in float32, 22 MB in float16) is over any 10 MB budget and not run."""


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, required=True, help="work folder (cohort, runs)")
    parser.add_argument("--epochs", type=int, default=None, help="default: the recipe's")
    parser.add_argument("--frames", type=int, default=None, help="frames per class, default: the recipe's")
    parser.add_argument("--budget-mb", type=float, default=10.0)
    parser.add_argument("--subjects", type=int, default=8)
    parser.add_argument("--results", type=Path, default=Path("examples/results/compact_cnn_simulated.md"))
    args = parser.parse_args()
    recipe = DefaultModelsConfig()
    cnn = recipe.cnn
    if args.epochs:
        cnn = replace(cnn, epochs=args.epochs)
    if args.frames:
        cnn = replace(cnn, max_frames_per_class=args.frames)
    manifest_path = args.out / "cohort" / "cohort.manifest.json"
    if not manifest_path.is_file():
        spec = CohortSpec(
            datasets=(2,),
            subjects={2: args.subjects},
            setpoints_n=recipe.setpoints_n,
            speeds_mm_s=recipe.speeds_mm_s,
        )
        simulate_cohort(
            args.out / "cohort", spec=spec, seed=recipe.seed, frame_size=recipe.frame_size, family="paper"
        )
    manifest = read_manifest(manifest_path)
    parts = {p: manifest.subjects(f"d2-{p}") for p in ("train", "val", "test")}
    entries = {p: [s for s in manifest.sessions if s.subject_id in ids] for p, ids in parts.items()}
    rows = []
    by_size: dict[int, dict[str, FrameSet]] = {}
    for arch, size in CANDIDATES:
        config = replace(cnn, architecture=arch, input_size=(size, size), seed=recipe.seed)
        if size not in by_size:
            by_size[size] = {
                p: balanced(load_frames(e, config.input_size), recipe.seed, config.max_frames_per_class)
                for p, e in entries.items()
            }
        frames = by_size[size]
        start = time.perf_counter()
        run = train_model(frames["train"], frames["val"], config, args.out / f"{arch}-{size}")
        seconds = time.perf_counter() - start
        assert run.checkpoint is not None
        test = evaluate_checkpoint(run.checkpoint, frames["test"])
        n_params = _parameters(run.checkpoint)
        rows.append((arch, size, n_params, n_params * 2 / 1e6, run.val_accuracy, test["accuracy"], seconds))
        print(rows[-1], flush=True)
        _write(rows, args, recipe, cnn, parts)


def _write(
    rows: list[tuple[str, int, int, float, float, float, float]],
    args: argparse.Namespace,
    recipe: DefaultModelsConfig,
    cnn: CNNTrainConfig,
    parts: dict[str, list[str]],
) -> None:
    fitting = [r for r in rows if r[3] <= args.budget_mb]
    best = max(fitting, key=lambda r: (r[4], -r[3]))
    lines = [
        "# Compact frame CNN for the shipped bundle (SIMULATED)\n",
        provenance("python examples/compact_cnn_study.py " + shlex.join(sys.argv[1:])).markdown(),
        "**SIMULATED** sessions from spinefuse.sim (one cohort of the 'paper' family: "
        f"{args.subjects} subjects at {', '.join(f'{f:g}' for f in recipe.setpoints_n)} N, "
        f"{', '.join(f'{v:g}' for v in recipe.speeds_mm_s)} mm/s, frames {recipe.frame_size[0]}×"
        f"{recipe.frame_size[1]} px, corruptions on). Subjects: train {parts['train']}, validation "
        f"{parts['val']}, test {parts['test']}. Every run: random init, {cnn.epochs} epochs, lr {cnn.lr}, "
        f"≤ {cnn.max_frames_per_class} frames per class, seed {recipe.seed}; the epoch with the best "
        "validation accuracy is kept.\n",
        f"Command: `python examples/compact_cnn_study.py --out <work folder> --epochs {cnn.epochs} --frames "
        f"{cnn.max_frames_per_class} --subjects {args.subjects}`. ResNet18, the previous "
        "default (11.2 M parameters, 22 MB even in float16), is over the budget and not a candidate.\n",
        "| architecture | input [px] | parameters | float16 size [MB] | val accuracy | test accuracy | "
        "training [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for arch, size, n, mb, val, test_acc, seconds in rows:
        lines.append(f"| {arch} | {size} | {n:,} | {mb:.1f} | {val:.3f} | {test_acc:.3f} | {seconds:.0f} |")
    lines.append(
        f"\nBest on validation accuracy among candidates ≤ {args.budget_mb:g} MB: **{best[0]} at "
        f"{best[1]}×{best[1]} px** (validation {best[4]:.3f}, test {best[5]:.3f}; {best[3]:.1f} MB in "
        "float16). Training times are wall-clock on a shared CPU and only comparable within this table; "
        f"with {len(parts['val'])} validation subject(s) the validation accuracies differ by noise of a "
        "few points.\n"
    )
    if len(rows) < len(CANDIDATES):
        missing = ", ".join(f"{a} at {n} px" for a, n in CANDIDATES[len(rows) :])
        lines.append(f"Not run (the study was stopped): {missing}.\n")
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text("\n".join(lines))


def _parameters(checkpoint: Path) -> int:
    from spinefuse.models.checkpoint import load_state

    state, _ = load_state(checkpoint)
    return sum(
        int(v.numel())
        for k, v in state.items()
        if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))
    )


if __name__ == "__main__":
    main()

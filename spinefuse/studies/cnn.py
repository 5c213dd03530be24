"""The paper's CNN study: k-fold cross-validation per architecture × mode (Table II) and the best model on
held-out test subjects (Table III, a confusion matrix).

Subjects: cross-validation runs over the manifest's train and val subjects of one dataset; the test
subjects are never seen until the end. In each fold the held-out subjects are only scored: the epoch is
chosen on an inner validation split of the training folds' subjects (`inner_split`), so a fold's accuracy
is not selected on the data that measures it. The final model trains on the train subjects, selects its
epoch on the val subjects and is scored once on the test subjects.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..checks import check_options
from ..config import Config
from ..errors import ConfigError
from ..fsutil import write_atomic
from ..io.manifest import read_manifest
from ..models.frames import TRAINING_MODES, TrainingMode, architecture
from ..notice import data_description
from ..paper import CV_FOLDS, TABLE_II, TABLE_III, table_ii_dict
from ..progress import CountProgress, StageProgress
from ..table import Table, markdown_table
from ..train.cnn import CNNTrainConfig, evaluate_checkpoint, train_model
from ..train.data import FrameSet, balanced, load_frames, subject_folds

MODE_TITLES = {"random": "random init", "finetune": "fine-tune all", "last-layer": "last layer"}
PAPER_FOLDS = CV_FOLDS
"""The paper's cross-validation: 5 folds over the train+val subjects (`spinefuse.paper.CV_FOLDS`)."""
QUICK_FOLDS = 2
"""Folds of a quick study (`CNNTrainConfig.preset("quick")`) unless folds are given."""


def study_folds(folds: int | None, *, quick: bool = False) -> int:
    """The folds a study runs: `folds` when given, else 2 for a quick study and the paper's 5 otherwise."""
    if folds is None:
        return QUICK_FOLDS if quick else PAPER_FOLDS
    if isinstance(folds, bool) or not isinstance(folds, int) or folds < 2:
        raise ConfigError(f"cross-validation needs at least 2 folds, not {folds!r}")
    return folds


INNER_VAL_FRACTION = 0.25
"""Share of a fold's training subjects held back (at least one) to choose the epoch on."""


def inner_split(
    subjects: Sequence[str], seed: int, fraction: float = INNER_VAL_FRACTION
) -> tuple[list[str], list[str]]:
    """(inner training, inner validation) subjects of a fold's training subjects: a seeded subject-level
    split with `fraction` of them (rounded, at least 1, leaving at least 1) for validation."""
    if len(subjects) < 2:
        raise ConfigError(
            f"a fold needs at least 2 training subjects to hold one back for choosing the epoch, found "
            f"{len(subjects)}; use fewer folds or more subjects"
        )
    n_val = min(len(subjects) - 1, max(1, round(fraction * len(subjects))))
    order = [subjects[i] for i in np.random.default_rng(seed).permutation(len(subjects))]
    return sorted(order[n_val:]), sorted(order[:n_val])


@dataclass(frozen=True)
class FoldResult(Config):
    """One cross-validation fold: the epoch chosen on the inner validation subjects, and the accuracy of
    that epoch's model on the held-out fold."""

    heldout_accuracy: float
    best_epoch: int
    inner_val_accuracy: float
    inner_train: tuple[str, ...]
    inner_val: tuple[str, ...]
    heldout: tuple[str, ...]


def cross_validate_fold(
    train: FrameSet,
    heldout: FrameSet,
    config: CNNTrainConfig,
    run_dir: Path,
    *,
    seed: int,
    progress: StageProgress | None = None,
    label: str = "",
) -> FoldResult:
    """Train on `train`'s inner-training subjects, choose the epoch on its inner-validation subjects, then
    score the chosen model once on `heldout` (which plays no part in training or in the choice)."""
    subjects = sorted(set(train.subjects.tolist()))
    inner_train, inner_val = inner_split(subjects, seed)
    run = train_model(
        balanced(train.subset(np.isin(train.subjects, inner_train)), seed, config.max_frames_per_class),
        balanced(train.subset(np.isin(train.subjects, inner_val)), seed, config.max_frames_per_class),
        config,
        run_dir,
        progress=progress,
        label=label,
    )
    assert run.checkpoint is not None
    scored = evaluate_checkpoint(run.checkpoint, balanced(heldout, seed, config.max_frames_per_class))
    return FoldResult(
        float(scored["accuracy"]),
        run.best_epoch,
        run.val_accuracy,
        tuple(inner_train),
        tuple(inner_val),
        tuple(sorted(set(heldout.subjects.tolist()))),
    )


@dataclass
class StudyResult:
    """Fold accuracies per architecture and mode (on the held-out folds), the chosen model and its test
    scores."""

    folds: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    fold_details: dict[str, dict[str, list[FoldResult]]] = field(default_factory=dict)
    """Per architecture and mode, each fold's chosen epoch, inner split and held-out accuracy."""
    best: tuple[str, str] | None = None
    test: dict[str, Any] | None = None
    checkpoint: Path | None = None
    out_dir: Path | None = None
    simulated: bool = False

    def table_ii(self) -> list[dict[str, Any]]:
        rows = []
        for arch, modes in self.folds.items():
            row: dict[str, Any] = {"architecture": arch}
            for mode, accs in modes.items():
                row[mode] = {"mean": float(np.mean(accs)), "std": float(np.std(accs)), "folds": accs}
            rows.append(row)
        return rows


def split_names(manifest_splits: dict[str, list[str]], dataset: int | str | None) -> tuple[str, str, str]:
    prefix = f"d{dataset}-" if dataset is not None and f"d{dataset}-train" in manifest_splits else ""
    names = (f"{prefix}train", f"{prefix}val", f"{prefix}test")
    missing = [n for n in names if n not in manifest_splits]
    if missing:
        raise ConfigError(
            f"the manifest has no split(s) {', '.join(missing)} (splits: "
            f"{', '.join(manifest_splits) or 'none'})"
        )
    return names


def run_cnn_study(
    manifest_path: str | Path,
    out_dir: str | Path,
    *,
    architectures: Sequence[str] = ("resnet18", "densenet121", "vgg11_bn"),
    modes: Sequence[TrainingMode] = TRAINING_MODES,
    folds: int = 5,
    base: CNNTrainConfig | None = None,
    dataset: int | str | None = 1,
    progress: StageProgress | None = None,
    load_progress: CountProgress | None = None,
) -> StudyResult:
    """Cross-validate every architecture × mode, then train and test the best; write tables to `out_dir`."""
    base = base or CNNTrainConfig()
    archs = [architecture(a).name for a in architectures]
    modes = check_options("training mode", modes, TRAINING_MODES)
    folds = study_folds(folds)
    for mode in modes:
        if mode != "random" and base.imagenet is None:
            raise ConfigError(
                f"mode {mode!r} starts from ImageNet weights: pass --imagenet-weights PATH (a local state "
                "dict file) or --imagenet-weights download (torchvision's download, needs a network), "
                "or choose --mode random"
            )
    if base.epochs < 1:
        raise ConfigError(f"training needs at least 1 epoch, not {base.epochs}")
    if any(m != "random" for m in modes):
        from ..models.frames import build_frame_model

        for arch in archs:  # fail before hours of training if the weights do not fit an architecture
            build_frame_model(arch, mode="finetune", imagenet=base.imagenet)
    manifest = read_manifest(manifest_path)
    train_name, val_name, test_name = split_names(manifest.splits, dataset)
    train_subjects, val_subjects = (
        manifest.subjects(train_name, dataset),
        manifest.subjects(val_name, dataset),
    )
    test_subjects = manifest.subjects(test_name, dataset)
    cv_subjects = sorted(set(train_subjects) | set(val_subjects))
    if not test_subjects:
        raise ConfigError(f"split {test_name!r} has no subjects of dataset {dataset}: nothing to test on")
    wanted = set(cv_subjects) | set(test_subjects)
    sessions = [
        s for s in manifest.sessions if s.subject_id in wanted and (dataset is None or s.dataset == dataset)
    ]
    groups = subject_folds(cv_subjects, folds, base.seed)
    fewest = min(len(cv_subjects) - len(g) for g in groups)
    if fewest < 2:
        raise ConfigError(
            f"{folds}-fold cross-validation over {len(cv_subjects)} subjects leaves a fold {fewest} training "
            "subject(s); each fold needs 2 (one held back to choose the epoch on): use fewer folds or more "
            "subjects"
        )
    frames = load_frames(sessions, base.input_size, progress=load_progress)
    out = Path(out_dir)
    result = StudyResult(out_dir=out, simulated=frames.simulated)

    def pick(subjects: Sequence[str]) -> FrameSet:
        return frames.subset(np.isin(frames.subjects, list(subjects)))

    for arch in archs:
        for mode in modes:
            config = replace(base, architecture=arch, mode=mode)
            details = []
            for k, heldout_group in enumerate(groups):
                train_group = [s for s in cv_subjects if s not in heldout_group]
                details.append(
                    cross_validate_fold(
                        pick(train_group),
                        pick(heldout_group),
                        config,
                        out / "cv" / f"{arch}-{mode}" / f"fold{k + 1}",
                        seed=config.seed + k,
                        progress=progress,
                        label=f"{arch} {mode} fold {k + 1}/{folds}",
                    )
                )
            result.folds.setdefault(arch, {})[mode] = [d.heldout_accuracy for d in details]
            result.fold_details.setdefault(arch, {})[mode] = details
    best_arch, best_mode = max(
        ((a, m) for a in archs for m in modes), key=lambda am: float(np.mean(result.folds[am[0]][am[1]]))
    )
    result.best = (best_arch, best_mode)
    final_config = replace(base, architecture=best_arch, mode=best_mode)
    final = train_model(
        balanced(pick(train_subjects), base.seed, base.max_frames_per_class),
        balanced(pick(val_subjects), base.seed, base.max_frames_per_class),
        final_config,
        out / "final",
        progress=progress,
        label=f"final {best_arch} {best_mode}",
    )
    assert final.checkpoint is not None
    result.checkpoint = final.checkpoint
    result.test = evaluate_checkpoint(final.checkpoint, balanced(pick(test_subjects), base.seed))
    write_study(result, out, base, folds, manifest.path)
    return result


def table_ii_markdown(result: StudyResult, folds: int) -> str:
    """Table II layout: rows architectures, columns modes, mean ± std of k-fold accuracy (ours vs paper)."""
    modes = [m for m in ("random", "finetune", "last-layer") if any(m in v for v in result.folds.values())]
    headers = ["architecture"]
    for m in modes:
        headers += [f"{MODE_TITLES[m]} (ours)", f"{MODE_TITLES[m]} (paper)"]
    rows: list[list[str]] = []
    for arch, by_mode in result.folds.items():
        cells = [arch]
        for m in modes:
            accs = by_mode.get(m)
            ours = f"{np.mean(accs):.3f} ± {np.std(accs):.3f}" if accs else "—"
            paper = TABLE_II[arch].get(m) if arch in TABLE_II else None
            cells += [ours, f"{paper[0]:.3f} ± {paper[1]:.3f}" if paper else "—"]
        rows.append(cells)
    return (
        f"{folds}-fold cross-validation accuracy over subjects, on each held-out fold; each fold's epoch "
        "was chosen on an inner validation split of its training subjects\n\n"
        + markdown_table(Table.of(headers, rows))
        + "\n"
    )


def confusion_table(
    confusion: Sequence[Sequence[int]], classes: Sequence[str] = ("gap", "vertebra")
) -> Table:
    """A confusion matrix (rows: true class, columns: predicted class; frame counts) as a table, its rows
    and columns named by `classes`."""
    return Table.of(
        ("true \\ predicted", *classes), ((name, *row) for name, row in zip(classes, confusion, strict=True))
    )


def table_iii_markdown(test: dict[str, Any], best: tuple[str, str]) -> str:
    """Table III layout: the confusion matrix of the best model on the test subjects."""
    return (
        f"Best model: {best[0]} ({MODE_TITLES[best[1]]}); test subjects {', '.join(test['subjects'])}; "
        f"n = {test['n']} frames; accuracy {test['accuracy']:.3f} (paper: {TABLE_III.accuracy:.3f}, "
        f"n = {TABLE_III.n_frames:,})\n\n" + markdown_table(confusion_table(test["confusion"])) + "\n"
    )


def write_study(result: StudyResult, out: Path, base: CNNTrainConfig, folds: int, manifest: Path) -> None:
    """tables.md, table_ii.csv and study.json, each written whole (temporary name, then renamed)."""
    out.mkdir(parents=True, exist_ok=True)
    assert result.best is not None and result.test is not None
    data = data_description(result.simulated)
    text = (
        f"# Frame CNN study\n\nData: {data}, from {manifest}.\n\n"
        + table_ii_markdown(result, folds)
        + "\n"
        + table_iii_markdown(result.test, result.best)
    )
    rows = io.StringIO()
    writer = csv.writer(rows)
    writer.writerow(["architecture", "mode", "mean_accuracy", "std_accuracy", "fold_accuracies"])
    for arch, by_mode in result.folds.items():
        for mode, accs in by_mode.items():
            writer.writerow(
                [
                    arch,
                    mode,
                    f"{np.mean(accs):.4f}",
                    f"{np.std(accs):.4f}",
                    " ".join(f"{a:.4f}" for a in accs),
                ]
            )
    doc = {
        "manifest": str(manifest),
        "simulated": result.simulated,
        "config": base.to_dict(),
        "folds": folds,
        "table_ii": result.table_ii(),
        "fold_details": {
            arch: {mode: [d.to_dict() for d in ds] for mode, ds in by_mode.items()}
            for arch, by_mode in result.fold_details.items()
        },
        "epoch_choice": "per fold, on an inner validation split of the training subjects "
        f"({INNER_VAL_FRACTION:.0%}, at least one subject); the held-out fold is only scored",
        "best": list(result.best),
        "test": result.test,
        "checkpoint": str(result.checkpoint),
        "paper_table_ii": table_ii_dict(),
    }
    for name, content in (
        ("tables.md", text),
        ("table_ii.csv", rows.getvalue()),
        ("study.json", json.dumps(doc, indent=2, default=str) + "\n"),
    ):
        write_atomic(out / name, content)

"""Training the facet / non-facet frame classifier on paramedian-sagittal sweeps (the paper's Dataset 3), and
scoring facet detection on held-out subjects in the paper's layout.

Frame labels, from the facet labels of each sweep (`Labels.facets`): a frame's position along the sweep
[mm] is the probe's position at the frame's time (`spinefuse.signals.grid`, the label coordinate); with d
its distance to the nearest labelled facet plane, the frame is *facet* when d ≤ `facet_margin_mm` (2 mm:
at 5 mm/s and 30 fps about 24 frames per plane), *non-facet* when d > `non_facet_margin_mm` (6 mm), and
left out in between (ambiguous: the simulated facet humps fade with a 2.5 mm Gaussian either side of the
plane). Labels that give only `t_ns` are placed where the probe was at that time.

Recipe: ResNet18 (random init by default; ImageNet init only when the config names weights), Adam and
the paper's step decay (`spinefuse.train.cnn.train_model`), class-balanced frames, trained on the
manifest's `d3-train` subjects with the epoch chosen on `d3-val`. The checkpoint (`facet.safetensors` +
`facet.json`, kind 'facet-classifier', classes ['non-facet', 'facet']) is then scored on every sweep of
the `d3-test` subjects: facet-frame accuracy (balanced) and the facet planes (`spinefuse.facet.detect`),
against the paper's 37/40 within 5 mm at 2.08 ± 2.63 mm (the other 3 at 8.43 ± 8.98 mm), and against a
chance detector (uniform random frame probabilities, same plane picking) computed on the same sweeps.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..errors import ConfigError
from ..fsutil import write_atomic
from ..io import Labels, Session, open_session
from ..io.manifest import ManifestSession, read_manifest
from ..models.checkpoint import load_state, save_tensors
from ..models.frames import Preprocessing
from ..models.loading import load_frame_model
from ..models.scoring_config import ScoringConfig
from ..notice import data_description
from ..progress import CountProgress, StageProgress
from ..studies.cnn import MODE_TITLES, confusion_table, split_names
from ..table import Table, markdown_table
from ..train.cnn import CNNTrainConfig, RunResult, evaluate_checkpoint, train_model
from ..train.data import FrameSet, balanced, collect_frames
from .evaluate import (
    CLINICAL_THRESHOLD_MM,
    DEFAULT_MIN_SEPARATION_MM,
    PAPER_FACETS,
    FacetTable,
    chance_errors,
    facet_table,
)

NON_FACET, FACET = 0, 1
FACET_CLASSES: tuple[str, str] = ("non-facet", "facet")
"""Output classes of the facet classifier, in order: index 1 is the facet probability."""
FACET_MARGIN_MM = 2.0
"""A frame within this distance [mm] of a labelled facet plane is a facet frame."""
NON_FACET_MARGIN_MM = 6.0
"""A frame farther than this [mm] from every labelled facet plane is a non-facet frame."""
CHANCE_DRAWS = 200
"""Draws of random frame probabilities per test sweep for the chance baseline."""


def facet_train_config(quick: bool = False, **overrides: Any) -> CNNTrainConfig:
    """The facet classifier's training settings: ResNet18, random init, otherwise the paper's CNN recipe
    (or `CNNTrainConfig.preset("quick")`); `overrides` on top (e.g. mode='finetune', imagenet=PATH)."""
    base = CNNTrainConfig.preset("quick") if quick else CNNTrainConfig()
    settings: dict[str, Any] = {"architecture": "resnet18", "mode": "random", **overrides}
    return replace(base, **settings)


def _frame_positions_mm(session: Session, t_ns: npt.ArrayLike) -> FloatArray:
    from ..signals.grid import fit_spine_axis, position_along_mm

    if session.pose is None:
        raise ConfigError(f"{session.source}: facet labels need a pose stream to place the frames")
    return position_along_mm(fit_spine_axis(session.pose), session.pose, t_ns)


def facet_frame_classes(
    session: Session,
    labels: Labels,
    facet_margin_mm: float = FACET_MARGIN_MM,
    non_facet_margin_mm: float = NON_FACET_MARGIN_MM,
) -> Int64Array:
    """Per frame of `session`: FACET, NON_FACET or -1 (left out). See the module docstring."""
    if not (0 <= facet_margin_mm <= non_facet_margin_mm):
        raise ConfigError(
            f"facet margins must satisfy 0 ≤ facet ({facet_margin_mm:g} mm) ≤ non-facet "
            f"({non_facet_margin_mm:g} mm)"
        )
    if session.frames is None:
        return np.empty(0, dtype=np.int64)
    t = session.frames.t_ns
    if not labels.facets:
        return np.full(len(t), -1, dtype=np.int64)
    planes = [float(f.position_mm) for f in labels.facets if f.position_mm is not None]
    timed = [int(f.t_ns) for f in labels.facets if f.position_mm is None and f.t_ns is not None]
    if timed:
        planes += [float(v) for v in _frame_positions_mm(session, timed) if np.isfinite(v)]
    if not planes:
        return np.full(len(t), -1, dtype=np.int64)
    position = _frame_positions_mm(session, t)
    with np.errstate(invalid="ignore"):
        d = np.min(np.abs(position[:, None] - np.asarray(planes)[None, :]), axis=1)
    out = np.full(len(t), -1, dtype=np.int64)
    out[d <= facet_margin_mm] = FACET
    out[d > non_facet_margin_mm] = NON_FACET
    return out


def load_facet_frames(
    sessions: Sequence[ManifestSession],
    input_size: tuple[int, int],
    *,
    facet_margin_mm: float = FACET_MARGIN_MM,
    non_facet_margin_mm: float = NON_FACET_MARGIN_MM,
    progress: CountProgress | None = None,
) -> FrameSet:
    """Every facet and non-facet frame of `sessions` (classes NON_FACET / FACET), resized to `input_size`."""

    def classes_of(entry: ManifestSession, session: Session, labels: Labels) -> Int64Array:
        if not labels.facets:
            raise ConfigError(f"{entry.path}: facet training needs frames and facet labels")
        return facet_frame_classes(session, labels, facet_margin_mm, non_facet_margin_mm)

    return collect_frames(
        sessions,
        input_size,
        classes_of,
        needs="facet training needs frames and facet labels",
        empty="no facet-labelled frames in the chosen sessions",
        progress=progress,
    )


def facet_counts(frames: FrameSet) -> dict[str, int]:
    return {
        "non-facet": int(np.sum(frames.classes == NON_FACET)),
        "facet": int(np.sum(frames.classes == FACET)),
    }


@dataclass
class FacetTrainResult:
    """The trained facet classifier and its scores on the test subjects."""

    checkpoint: Path
    run: RunResult
    config: CNNTrainConfig
    settings: dict[str, Any]
    test_frames: dict[str, Any]
    """Facet-frame accuracy and confusion (rows true non-facet, facet; columns predicted) on balanced test
    frames."""
    detections: list[dict[str, Any]]
    """One entry per labelled test facet plane: session, subject, level, side, labelled/detected mm, error."""
    table: FacetTable
    chance: FacetTable
    """The table of the chance detector (every plane of every draw)."""
    mean_error_mm: float
    """Mean error over all test planes [mm]."""
    chance_mean_error_mm: float
    """Mean error of the chance detector [mm]."""
    simulated: bool
    out_dir: Path
    subjects: dict[str, list[str]] = field(default_factory=dict)


def train_facet(
    manifest: str | Path,
    out_dir: str | Path,
    config: CNNTrainConfig,
    dataset: int | str | None = 3,
    progress: StageProgress | None = None,
    *,
    min_separation_mm: float = DEFAULT_MIN_SEPARATION_MM,
    facet_margin_mm: float = FACET_MARGIN_MM,
    non_facet_margin_mm: float = NON_FACET_MARGIN_MM,
) -> FacetTrainResult:
    """Train the facet classifier on the train split, pick the epoch on val, score facet detection on test.

    Writes to `out_dir`: `run-facet2mm-nonfacet6mm/` (per-epoch state: an interrupted run with the same
    settings, subjects and margins resumes), `facet.safetensors` + `facet.json` (the model), `facets.md`
    and `facets.json` (the table and every detection), each written whole.
    """
    if config.mode != "random" and config.imagenet is None:
        raise ConfigError(
            f"mode {config.mode!r} starts from ImageNet weights: give them (--imagenet-weights PATH or "
            "'download'), or train with random init (the default for the facet classifier)"
        )
    if config.epochs < 1:
        raise ConfigError(f"training needs at least 1 epoch, not {config.epochs}")
    doc = read_manifest(manifest)
    train_name, val_name, test_name = split_names(doc.splits, dataset)
    subjects = {name: doc.subjects(name, dataset) for name in (train_name, val_name, test_name)}
    for name, ids in subjects.items():
        if not ids:
            raise ConfigError(f"split {name!r} has no subjects of dataset {dataset}")

    def sessions_of(split: str) -> list[ManifestSession]:
        ids = set(subjects[split])
        return [s for s in doc.sessions if s.subject_id in ids and (dataset is None or s.dataset == dataset)]

    def on_load(what: str) -> CountProgress | None:
        return (lambda done, total: progress(what, done, total)) if progress else None

    margins = {"facet_margin_mm": facet_margin_mm, "non_facet_margin_mm": non_facet_margin_mm}
    frames = {
        split: load_facet_frames(
            sessions_of(split), config.input_size, **margins, progress=on_load(f"reading {split} frames")
        )
        for split in (train_name, val_name, test_name)
    }
    for split, part in frames.items():
        if min(facet_counts(part).values()) == 0:
            raise ConfigError(
                f"the {split} subjects have no frames of one class ({facet_counts(part)}); check the facet "
                "labels and margins"
            )
    out = Path(out_dir)
    train_set = balanced(frames[train_name], config.seed, config.max_frames_per_class)
    val_set = balanced(frames[val_name], config.seed, config.max_frames_per_class)
    run_dir = (
        out / f"run-facet{facet_margin_mm:g}mm-nonfacet{non_facet_margin_mm:g}mm"
    )  # other labels: new run
    run = train_model(
        train_set, val_set, config, run_dir, progress=progress, label=f"facet {config.architecture}"
    )
    assert run.checkpoint is not None
    settings = margins | {
        "min_separation_mm": min_separation_mm,
        "threshold_mm": CLINICAL_THRESHOLD_MM,
        "dataset": dataset,
        "chance_draws": CHANCE_DRAWS,
    }
    checkpoint = _save_facet_checkpoint(run.checkpoint, out / "facet", train_set, val_set, settings)
    test_set = balanced(frames[test_name], config.seed, config.max_frames_per_class)
    test_frames = evaluate_checkpoint(checkpoint, test_set)
    detections, errors, chance = _detect_on(
        sessions_of(test_name), checkpoint, config, min_separation_mm, progress
    )
    simulated = all(part.simulated for part in frames.values())
    result = FacetTrainResult(
        checkpoint=checkpoint,
        run=run,
        config=config,
        settings=settings,
        test_frames=test_frames,
        detections=detections,
        table=facet_table(errors),
        chance=facet_table(chance),
        mean_error_mm=float(np.mean(errors)),
        chance_mean_error_mm=float(np.mean(chance)) if chance else float("nan"),
        simulated=simulated,
        out_dir=out,
        subjects=subjects,
    )
    write_facet_report(result, doc.path)
    return result


def _save_facet_checkpoint(
    best: Path, stem: Path, train: FrameSet, val: FrameSet, settings: dict[str, Any]
) -> Path:
    """The best epoch's weights with a facet sidecar (kind 'facet-classifier', classes non-facet/facet)."""
    state, doc = load_state(best)
    doc = {k: v for k, v in doc.items() if k not in ("software", "weights_sha256")}
    training = dict(doc.get("training", {}))
    training |= {
        "train_frames": facet_counts(train),
        "val_frames": facet_counts(val),
        "labels": {
            "facet_margin_mm": settings["facet_margin_mm"],
            "non_facet_margin_mm": settings["non_facet_margin_mm"],
            "rule": "facet: within facet_margin_mm of a labelled facet plane along the sweep; non-facet: "
            "farther than non_facet_margin_mm from every plane; frames in between left out",
        },
        "dataset": settings["dataset"],
    }
    doc |= {
        "kind": "facet-classifier",
        "classes": list(FACET_CLASSES),
        "positive_class": "facet",
        "training": training,
        "detection": {
            "min_separation_mm": settings["min_separation_mm"],
            "rule": "the two most probable frames at least min_separation_mm apart "
            "(spinefuse.facet.evaluate)",
        },
    }
    return save_tensors(stem, state, doc)


def _detect_on(
    sessions: Sequence[ManifestSession],
    checkpoint: Path,
    config: CNNTrainConfig,
    min_separation_mm: float,
    progress: StageProgress | None,
) -> tuple[list[dict[str, Any]], list[float], list[float]]:
    """Facet planes on every test sweep: one record per labelled plane, our errors, the chance errors."""
    from .detect import detect_facets, labelled_facets

    model = load_frame_model(checkpoint, positive_class="facet")
    scoring = ScoringConfig(stride=1, threads=config.threads) if config.threads else ScoringConfig(stride=1)
    records: list[dict[str, Any]] = []
    errors: list[float] = []
    chance: list[float] = []
    for k, entry in enumerate(sessions, start=1):
        session = open_session(entry.path)
        found = detect_facets(session, model, min_separation_mm=min_separation_mm, scoring=scoring)
        truth = labelled_facets(session, session.labels, found.level)
        for side, plane in found.planes.items():
            if plane.error_mm is None:
                continue
            errors.append(plane.error_mm)
            records.append(
                {
                    "session_id": entry.session_id,
                    "subject_id": entry.subject_id,
                    "level": found.level,
                    "side": side,
                    "labelled_mm": plane.labelled_mm,
                    "detected_mm": plane.position_mm,
                    "error_mm": plane.error_mm,
                    "probability": plane.probability,
                    "base_position_m": list(plane.base_position_m) if plane.base_position_m else None,
                }
            )
        finite = found.positions_mm[np.isfinite(found.positions_mm)]
        if truth and len(finite) >= 2:
            chance += chance_errors(
                finite,
                truth,
                min_separation_mm,
                first_side=found.first_side,
                draws=CHANCE_DRAWS,
                seed=config.seed + k,
            )
        if progress:
            progress("facet planes of the test sweeps", k, len(sessions))
    if not errors:
        raise ConfigError("the test sweeps have no facet labels to score the detection against")
    return records, errors, chance


def facets_markdown(result: FacetTrainResult, manifest: Path | str | None = None) -> str:
    """The paper's facet result beside ours, the chance baseline, the frame accuracy and every plane."""
    data = data_description(result.simulated)
    test_subjects = next((v for k, v in result.subjects.items() if k.endswith("test")), [])
    n_sweeps = len({d["session_id"] for d in result.detections})
    acc = result.test_frames
    c = result.chance
    chance_share = c.within / c.n if c.n else float("nan")
    lines = [
        "# Facet-joint detection (paramedian-sagittal sweeps)",
        "",
        f"Data: {data}" + (f", from {manifest}" if manifest else "") + ".",
        f"Test subjects: {', '.join(test_subjects)} ({n_sweeps} sweeps, {result.table.n} facet planes); the "
        f"paper: 4 subjects × 5 vertebrae × 2 facets = 40.",
        f"Model: {result.config.architecture} ({MODE_TITLES.get(result.config.mode, result.config.mode)}), "
        f"{result.config.input_size[0]}×{result.config.input_size[1]} px, best epoch {result.run.best_epoch} "
        f"of {result.config.epochs} (val facet-frame accuracy {result.run.val_accuracy:.3f}); "
        f"checkpoint {result.checkpoint}.",
        f"Planes: the two most probable frames ≥ {result.settings['min_separation_mm']:g} mm apart; error = "
        f"|detected − labelled| along the sweep; within means < {result.table.threshold_mm:g} mm.",
        "",
        result.table.markdown(PAPER_FACETS),
        f"Mean error over all {result.table.n} planes: {result.mean_error_mm:.2f} mm. Chance (uniform random "
        f"frame probabilities, same plane picking, {CHANCE_DRAWS} draws per sweep): "
        f"{100 * chance_share:.1f} % of planes within {c.threshold_mm:g} mm, mean error "
        f"{result.chance_mean_error_mm:.2f} mm.",
        "",
        f"Test facet-frame accuracy (class-balanced, n = {acc['n']}): {acc['accuracy']:.3f} (chance 0.5)",
        "",
        markdown_table(confusion_table(acc["confusion"], ("non-facet", "facet"))),
        "",
        markdown_table(
            Table.of(
                ("session", "level", "side", "labelled [mm]", "detected [mm]", "error [mm]", "probability"),
                (
                    (
                        d["session_id"],
                        d["level"] or "–",
                        d["side"],
                        f"{d['labelled_mm']:.2f}",
                        f"{d['detected_mm']:.2f}",
                        f"{d['error_mm']:.2f}",
                        f"{d['probability']:.3f}",
                    )
                    for d in result.detections
                ),
            )
        ),
    ]
    return "\n".join(lines) + "\n"


def write_facet_report(result: FacetTrainResult, manifest: Path | str | None = None) -> None:
    """facets.md and facets.json in `result.out_dir`, each written whole (temporary name, then renamed)."""
    out = result.out_dir
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "simulated": result.simulated,
        "manifest": str(manifest) if manifest else None,
        "checkpoint": str(result.checkpoint),
        "config": result.config.to_dict(),
        "settings": result.settings,
        "subjects": result.subjects,
        "training": {
            "best_epoch": result.run.best_epoch,
            "val_accuracy": result.run.val_accuracy,
            "history": result.run.history,
        },
        "preprocessing": Preprocessing(input_size=result.config.input_size).to_dict(),
        "test_frames": result.test_frames,
        "table": result.table.to_dict(),
        "mean_error_mm": result.mean_error_mm,
        "chance": result.chance.to_dict() | {"mean_error_mm": result.chance_mean_error_mm},
        "paper": PAPER_FACETS.to_dict(),
        "detections": result.detections,
    }
    for name, content in (
        ("facets.md", facets_markdown(result, manifest)),
        ("facets.json", json.dumps(doc, indent=2, default=str) + "\n"),
    ):
        write_atomic(out / name, content)

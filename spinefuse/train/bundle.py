"""One command from a lab's labelled recordings to a model bundle (`spinefuse train bundle`).

From a cohort manifest (data_schema/cohort_manifest.schema.json) whose sessions carry level labels:

1. subjects split into train / val / test: the manifest's `train`, `val` and `test` splits when it has all
   three, else by subject with a fixed seed (about 20 % test, 20 % val, at least one subject each);
2. the frame CNN's subject-level k-fold cross-validation over the train and val subjects (accuracy of each
   fold's model at its last epoch on the fold's own subjects: no epoch is picked on the fold it reports);
3. the frame CNN for the bundle: trained on the train subjects, its epoch chosen on the val subjects;
4. the force-only, US-only and fusion localisers on the signals the new CNN makes, epochs chosen on val;
   then the fusion network trained with modality dropout, and the fusion design chosen on val
   (`train.designs`: early, early-dropout, late or gated), recorded in bundle.json;
5. held-out scores on the test subjects into bundle.json: frame accuracy, and per method the levels correct /
   abstained / wrong / missed with every test recording run through `analyze` with its defaults
   (`train.heldout`), as a user would.

With `BundleTrainConfig.init` (`train bundle --init BUNDLE`) every network starts from that bundle's
weights (`InitWeights`) instead of a random initialisation, and bundle.json's `trained_on.init` says which.

Resumable: the work lives in `<out>.building/` beside the target until the bundle is complete; every
finished stage is recorded in its `stages.json` with the recipe's hash, and a rerun with the same recipe
and manifest skips it (the CNN runs also resume inside an interrupted epoch loop). A finished bundle
replaces `out` only when `out` is absent or is a bundle.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..fsutil import swap_folder
from ..fusion.bundle import check_bundle_target, copy_checkpoint, load_bundle, models_sha256, write_bundle
from ..fusion.designs import FusionDesign
from ..fusion.localiser import load_localiser
from ..fusion.ranges import ScanFigures, TrainedRanges, scan_figures
from ..fusion.sequence import Sequence1D
from ..io import open_session
from ..io.manifest import Manifest, ManifestSession, read_manifest
from ..levels.scheme import METHOD_NAMES, TRUSTED_FIRST, Method
from ..models.loading import load_frame_model
from ..notice import SIMULATED
from ..progress import StageProgress
from ..signals.settings import SignalSettings
from .augment import FrameAugmentation
from .cnn import CNNTrainConfig, check_init, evaluate_checkpoint, train_model
from .data import balanced, load_frames, subject_folds
from .designs import DROPOUT_CHECKPOINT, choose_folder_design
from .fusion import FusionTrainConfig, localiser_network, session_sequence, train_fusion
from .heldout import SCORED_BY, HeldOutRecording, pipeline_scores, summary, training_bundle
from .reliability import evaluate_localiser

MIN_TRAIN_SUBJECTS = 1
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class BundleTrainConfig:
    """The recipe of `train_bundle` (recorded in bundle.json)."""

    cnn: CNNTrainConfig = field(
        default_factory=lambda: CNNTrainConfig.preset(
            "quick", mode="random", epochs=6, max_frames_per_class=600, augment=FrameAugmentation()
        )
    )
    folds: int = 3
    """Subject-level folds of the frame CNN's cross-validation (0 or 1: none)."""
    fusion_epochs: int = 40
    fusion_dropout: float = 0.5
    """Share of training sequences per epoch the `early-dropout` fusion network sees with one input removed
    or corrupted (`train.default.DefaultModelsConfig.fusion_dropout`)."""
    signals: SignalSettings = field(default_factory=SignalSettings)
    seed: int = 0
    dataset: int | str | None = None
    """Only the manifest's sessions of this dataset (None: all)."""
    init: str | None = None
    """A bundle folder whose weights every network starts from instead of a random initialisation (the
    frame CNN, each localiser of the same variant, the `early-dropout` network from that bundle's design
    checkpoint or else its fusion localiser); None: random. Its frame CNN must have the recipe's
    architecture and input size."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self) | {"signals": self.signals.to_dict()}

    def needed_subjects(self) -> int:
        """Labelled subjects the recipe needs: test + val + train, and enough for the folds."""
        return max(len(SPLITS) - 1 + MIN_TRAIN_SUBJECTS, self.folds if self.folds > 1 else 0)


@dataclass(frozen=True)
class InitWeights:
    """The checkpoints of a bundle that `train_bundle` starts from (`BundleTrainConfig.init`)."""

    root: Path
    frame_cnn: Path
    localisers: dict[Method, Path]
    dropout: Path
    """What the `early-dropout` network starts from: the bundle's design checkpoint, else its fusion."""
    record: dict[str, Any]
    """bundle.json `trained_on.init`: the folder, its models SHA-256, what it was trained on."""
    simulated: bool | None

    @classmethod
    def of(cls, root: str | Path) -> InitWeights:
        """The weights of the bundle in `root`; `ConfigError` naming it when it lacks a frame CNN or a
        localiser of each variant."""
        root = Path(root)
        bundle = load_bundle(root)
        doc = bundle.info
        missing = [v for v in TRUSTED_FIRST if not doc.localisers.get(v)]
        if doc.frame_cnn is None or missing:
            what = ", ".join(
                (["frame CNN"] if doc.frame_cnn is None else []) + [f"{v} localiser" for v in missing]
            )
            raise ConfigError(
                f"{root}: --init needs a bundle with a frame CNN and all three localisers ({what} missing)"
            )
        localisers: dict[Method, Path] = {v: root / str(doc.localisers[v]) for v in TRUSTED_FIRST}
        design = bundle.design
        dropout = root / design.checkpoint if design.checkpoint else localisers["fusion"]
        trained = doc.trained_on
        record = {
            "bundle": str(root.resolve()),
            "models_sha256": models_sha256(bundle.describe()),
            "created_by": doc.created_by,
            "trained_on": None if trained is None else trained.description,
            "note": "every network started from this bundle's weights instead of a random initialisation",
        }
        return cls(root, root / doc.frame_cnn, localisers, dropout, record, bundle.trained_on_simulated)


def _fusion_config(
    variant: Method, config: BundleTrainConfig, init: Path | None, **extra: Any
) -> FusionTrainConfig:
    """The localiser recipe of `variant`, with the network of `init` when fine-tuning from it."""
    base = FusionTrainConfig(variant=variant, epochs=config.fusion_epochs, seed=config.seed, **extra)
    return base if init is None else replace(base, network=localiser_network(init))


def _labelled(manifest: Manifest, dataset: int | str | None) -> tuple[list[ManifestSession], list[str]]:
    """Sessions with frames and at least one labelled level, and why each other session was left out."""
    keep: list[ManifestSession] = []
    skipped: list[str] = []
    for entry in manifest.sessions:
        if dataset is not None and entry.dataset != dataset:
            continue
        session = open_session(entry.path)
        if session.labels is None or not session.labels.levels:
            skipped.append(f"{entry.session_id}: no level labels")
        elif session.frames is None or session.pose is None or session.wrench is None:
            skipped.append(f"{entry.session_id}: needs frames, pose and wrench")
        else:
            keep.append(entry)
    return keep, skipped


def split_subjects(manifest: Manifest, subjects: Sequence[str], seed: int) -> dict[str, list[str]]:
    """Train / val / test subjects: the manifest's own splits when it names all three, else by seed."""
    present = set(subjects)
    if all(name in manifest.splits for name in SPLITS):
        split = {name: sorted(present & set(manifest.splits[name])) for name in SPLITS}
        if all(split.values()):
            return split
    order = [subjects[i] for i in np.random.default_rng(seed).permutation(len(subjects))]
    n_test = max(1, math.ceil(0.2 * len(order)))
    n_val = max(1, math.ceil(0.2 * len(order)))
    return {
        "test": sorted(order[:n_test]),
        "val": sorted(order[n_test : n_test + n_val]),
        "train": sorted(order[n_test + n_val :]),
    }


class ResumableStages:
    """`stages.json` in the work folder: what finished, under which recipe hash."""

    def __init__(self, work: Path, key: str) -> None:
        self.path = work / "stages.json"
        self.key = key
        self.done: dict[str, Any] = {}
        if self.path.is_file():
            try:
                doc = json.loads(self.path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise ConfigError(
                    f"{self.path}: cannot read the record of finished stages ({exc}); "
                    "delete the folder to start afresh"
                ) from exc
            if doc.get("key") == key:
                self.done = dict(doc.get("stages", {}))

    def get(self, stage: str) -> Any:
        return self.done.get(stage)

    def finish(self, stage: str, result: Any) -> None:
        self.done[stage] = result
        tmp = self.path.with_name(".stages.json.partial")
        tmp.write_text(json.dumps({"key": self.key, "stages": self.done}, indent=2))
        tmp.replace(self.path)


def _recipe_key(config: BundleTrainConfig, manifest: Path, sessions: Sequence[ManifestSession]) -> str:
    doc = {
        "config": config.to_dict(),
        "manifest": str(manifest.resolve()),
        "sessions": [[s.session_id, s.subject_id, str(s.path)] for s in sessions],
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def stage_progress(report: StageProgress, stage: str) -> Callable[..., None]:
    """A progress callback (`(done, total)` or `(label, done, total)`) reporting under `stage`."""

    def callback(*args: Any) -> None:
        report(stage, int(args[-2]), int(args[-1]))

    return callback


def train_bundle(
    manifest_path: str | Path,
    out_dir: str | Path,
    config: BundleTrainConfig | None = None,
    *,
    progress: StageProgress | None = None,
) -> Path:
    """Train a bundle from the labelled sessions of a manifest into `out_dir`; returns bundle.json's path.

    Raises `ConfigError` when the manifest has too few labelled subjects (the message says how many are
    needed and which sessions were left out), or when `out_dir` exists and is not a bundle."""
    config = config or BundleTrainConfig()
    manifest_path = Path(manifest_path)
    out = Path(out_dir)
    check_bundle_target(out)
    manifest = read_manifest(manifest_path)
    sessions, skipped = _labelled(manifest, config.dataset)
    subjects = sorted({s.subject_id for s in sessions})
    need = config.needed_subjects()
    if len(subjects) < need:
        why = f" (left out: {'; '.join(skipped)})" if skipped else ""
        folds = f", and at least {config.folds} for {config.folds}-fold CV" if config.folds > 1 else ""
        raise ConfigError(
            f"{manifest_path}: {len(subjects)} labelled subject(s) ({', '.join(subjects) or 'none'}); "
            f"training a bundle needs at least {need}: one to test, one to validate, "
            f"{need - 2} to train{folds}"
            f". Label more recordings with `spinefuse label`{why}"
        )
    init = None if config.init is None else InitWeights.of(config.init)
    if init is not None:
        check_init(init.frame_cnn, config.cnn)
    work = out.with_name(f".{out.name}.building")
    work.mkdir(parents=True, exist_ok=True)
    stages = ResumableStages(work, _recipe_key(config, manifest_path, sessions))

    def report(stage: str, done: int, total: int) -> None:
        if progress:
            progress(stage, done, total)

    split = split_subjects(manifest, subjects, config.seed)
    entries = {part: [s for s in sessions if s.subject_id in split[part]] for part in SPLITS}
    cnn = config.cnn

    def frames_of(part_entries: Sequence[ManifestSession]) -> Any:
        return balanced(load_frames(part_entries, cnn.input_size), config.seed, cnn.max_frames_per_class)

    cv = stages.get("cv")
    if cv is None:
        cv = {"folds": []}
        if config.folds > 1:
            pool = split["train"] + split["val"]
            for k, fold in enumerate(subject_folds(pool, config.folds, config.seed), start=1):
                others = [s for s in sessions if s.subject_id in pool and s.subject_id not in fold]
                held = [s for s in sessions if s.subject_id in fold]
                run = train_model(
                    frames_of(others),
                    frames_of(held),
                    cnn,
                    work / "cv" / f"fold{k}",
                    progress=stage_progress(report, f"frame CNN, fold {k}/{config.folds}"),
                    label=f"fold {k}",
                    init=None if init is None else init.frame_cnn,
                )
                cv["folds"].append({"subjects": fold, "last_epoch_accuracy": run.history[-1]["val_accuracy"]})
            accs = [f["last_epoch_accuracy"] for f in cv["folds"]]
            cv |= {"mean_accuracy": float(np.mean(accs)), "std_accuracy": float(np.std(accs))}
        stages.finish("cv", cv)
        shutil.rmtree(work / "cv", ignore_errors=True)

    cnn_path = work / "frame_cnn.safetensors"
    frame_cnn = stages.get("frame_cnn")
    if frame_cnn is None or not cnn_path.is_file():
        run = train_model(
            frames_of(entries["train"]),
            frames_of(entries["val"]),
            cnn,
            work / "cnn",
            progress=lambda _l, d, t: report("frame CNN for the bundle", d, t),
            label="bundle frame CNN",
            init=None if init is None else init.frame_cnn,
        )
        assert run.checkpoint is not None
        copy_checkpoint(run.checkpoint, cnn_path)
        test = evaluate_checkpoint(cnn_path, frames_of(entries["test"]))
        frame_cnn = {
            "best_epoch": run.best_epoch,
            "val_accuracy": run.val_accuracy,
            "test_accuracy": test["accuracy"],
        }
        stages.finish("frame_cnn", frame_cnn)
        shutil.rmtree(work / "cnn", ignore_errors=True)

    model = load_frame_model(cnn_path)
    seqs: dict[str, list[Sequence1D]] = {part: [] for part in SPLITS}
    todo = [(part, e) for part in SPLITS for e in entries[part]]
    simulated = True
    trained_figures: list[ScanFigures] = []  # what the localisers learn from: the train sessions
    for done, (part, entry) in enumerate(todo, start=1):
        session = open_session(entry.path)
        simulated &= bool(session.metadata.get("simulated", False))
        if part == "train":
            trained_figures.append(scan_figures(session))
        seqs[part].append(
            session_sequence(
                session,
                model,
                session_id=entry.session_id,
                subject_id=entry.subject_id,
                settings=config.signals,
            )
        )
        report("signals of the sessions", done, len(todo))

    localisers: dict[Method, Path] = {}
    held_out: dict[str, Any] = {}
    retrained = False
    for variant in TRUSTED_FIRST:
        path = work / f"{variant}.safetensors"
        result = stages.get(variant)
        if result is None or not path.is_file():
            retrained = True
            start = None if init is None else init.localisers[variant]
            fusion_run = train_fusion(
                seqs["train"],
                seqs["val"],
                _fusion_config(variant, config, start),
                work / variant,
                progress=stage_progress(report, f"{METHOD_NAMES[variant]} localiser"),
                signals=config.signals,
                simulated=simulated,
                init=start,
            )
            assert fusion_run.checkpoint is not None
            evaluation = evaluate_localiser(load_localiser(fusion_run.checkpoint), seqs["test"])
            result = {"best_epoch": fusion_run.best_epoch, "calibration": evaluation.calibration.summary()}
            stages.finish(variant, result)
        localisers[variant] = work / variant
        held_out[variant] = result
    design_doc = None if retrained else stages.get("fusion_design")
    dropout = work / f"{DROPOUT_CHECKPOINT}.safetensors"
    if design_doc is None or not dropout.is_file():
        retrained = True
        start = None if init is None else init.dropout
        design_run = train_fusion(
            seqs["train"],
            seqs["val"],
            _fusion_config("fusion", config, start, modality_dropout=config.fusion_dropout),
            work / DROPOUT_CHECKPOINT,
            progress=stage_progress(report, "fusion localiser with modality dropout"),
            signals=config.signals,
            simulated=simulated,
            init=start,
        )
        assert design_run.checkpoint is not None
        design_doc = choose_folder_design(work, seqs["val"]).to_dict()
        stages.finish("fusion_design", design_doc)
    design = FusionDesign.from_dict(design_doc)
    scored = None if retrained else stages.get("held_out_levels")
    if scored is None:  # the published level scores: the test recordings through `analyze`, as users run it
        bundle = training_bundle(
            work, cnn_path, localisers, config.signals, simulated=simulated, design=design
        )
        tests = [HeldOutRecording(e.path, e.session_id, e.subject_id) for e in entries["test"]]
        found = pipeline_scores(bundle, tests, progress=report)
        scored = {v: summary(found.decoded[v], found.raw[v]) for v in found.decoded}
        stages.finish("held_out_levels", scored)
    # the pipeline's counts win over anything a stage from an older run recorded under the same keys
    held_out = {v: doc | scored[v] for v, doc in held_out.items()}
    started = {} if init is None else {"init": init.record}
    if init is not None:  # every session the weights have seen: this manifest's and the init bundle's
        simulated = simulated and init.simulated is True
    description = f"labelled sessions of {manifest_path.name}" + (f" ({SIMULATED})" if simulated else "")
    if init is not None:
        description += f", starting from the weights of the bundle {init.root} ({init.record['trained_on']})"

    bundle_json = write_bundle(
        work,
        localisers=localisers,
        settings=config.signals,
        frame_cnn=cnn_path,
        trained_on={
            "simulated": simulated,
            "description": description,
            "manifest": str(manifest_path.resolve()),
            "recipe": config.to_dict(),
            "subjects": split,
            "sessions": {part: [s.session_id for s in v] for part, v in entries.items()},
            "left_out": skipped,
            "frame_cnn_cv": cv,
            "held_out": {
                "frame_cnn_accuracy": frame_cnn["test_accuracy"],
                "scored_by": SCORED_BY,
                "localisers": held_out,
            },
        }
        | started,
        created_by="spinefuse train bundle",
        design=design,
        ranges=TrainedRanges.covering(trained_figures),
    )
    (work / "stages.json").unlink(missing_ok=True)
    check_bundle_target(out)
    swap_folder(work, out)
    return out / bundle_json.name

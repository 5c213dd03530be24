"""The default model bundle: the recipe that trained the bundle shipped in the package.

No labelled public data exists, so the models `spinefuse analyze` uses out of the box are trained by the
project's own recipe on SIMULATED sessions: one Dataset-2-like cohort (each subject scanned at 10 and
15 N, 20 mm/s, corruptions at the 'paper' rates) per domain-randomisation family of `spinefuse.sim`
(`DefaultModelsConfig.families`), pooled by their subject-level splits; epochs are chosen on the
validation subjects. Held-out scores: the test subjects of the training families, and every session of
families the training never saw (`held_out_families`). A rerun with the same settings and seed simulates
the same sessions and draws the same initialisations and shuffles (`tests/train/test_default.py` retrains
a shrunk recipe and checks that its held-out scores come out the same).
They are a working default, not a clinical model: the bundle and every report made with it say what they
were trained on. Train your own with `spinefuse train cnn` and `spinefuse train fusion`, or this recipe with
other settings, and pass `--models`.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

from .. import __version__
from ..config import Config
from ..errors import ConfigError
from ..evaluate.levels import SessionScores
from ..fsutil import write_json
from ..fusion.bundle import check_bundle_target, existing_bundle_document, write_bundle
from ..fusion.designs import DESIGNS, FusionDesign
from ..fusion.localiser import load_localiser
from ..fusion.ranges import ranges_of_sessions
from ..fusion.sequence import Sequence1D
from ..io import open_session
from ..io.manifest import ManifestSession, read_manifest
from ..levels.scheme import METHOD_NAMES, TRUSTED_FIRST, Method
from ..models.loading import load_frame_model
from ..notice import SIMULATED, SIMULATOR
from ..progress import StageProgress
from ..signals.settings import SignalSettings
from .augment import FrameAugmentation
from .cnn import CNNTrainConfig, evaluate_checkpoint, train_model
from .data import balanced, load_frames
from .designs import DROPOUT_CHECKPOINT, choose_folder_design
from .fusion import FusionTrainConfig, session_sequence, train_fusion
from .heldout import (
    SCORED_BY,
    HeldOutRecording,
    InputRemoved,
    PipelineScores,
    pipeline_scores,
    summary,
    training_bundle,
)
from .reliability import LocaliserEvaluation, evaluate_localiser


@dataclass(frozen=True)
class DefaultModelsConfig(Config):
    """The recipe of the default bundle (every field is recorded in bundle.json)."""

    subjects: int = 3
    """Subjects per training family (subject-level split: 3 gives 1 train, 1 val, 1 test)."""
    families: tuple[str, ...] = ("paper", "invivo", "phantom", "lowcontrast")
    """Randomisation families trained on (`spinefuse.sim.list_families()`)."""
    held_out_families: tuple[str, ...] = ("grabber",)
    """Families never trained on: every session of theirs is a held-out test."""
    held_out_subjects: int = 2
    """Subjects per held-out family."""
    setpoints_n: tuple[float, ...] = (10.0, 15.0)
    speeds_mm_s: tuple[float, ...] = (20.0,)
    frame_size: tuple[int, int] = (128, 96)
    seed: int = 0
    cnn: CNNTrainConfig = field(
        default_factory=lambda: CNNTrainConfig.preset(
            "quick",
            architecture="small_resnet",
            mode="random",
            epochs=12,
            lr_step_epochs=6,
            max_frames_per_class=300,
            input_size=(48, 48),
            augment=FrameAugmentation(),
        )
    )
    """The compact `small_resnet` at 48×48 px (1.2 MB in float32), the candidate with the best validation
    accuracy in `examples/compact_cnn_study.py --subjects 12` (examples/results/compact_cnn_simulated.md),
    trained on augmented frames for 12 epochs: chosen over 4 epochs without augmentation, with per-frame
    standardisation, and 4 or 8 epochs on new subjects of the training families
    (examples/results/cnn_augmentation_simulated.md)."""
    fusion_epochs: int = 40
    fusion_dropout: float = 0.5
    """Share of training sequences per epoch that the `early-dropout` fusion network sees with one input
    removed or corrupted (`train.fusion.corrupt_input`); the paper's fusion network is trained without."""
    signals: SignalSettings = field(default_factory=SignalSettings)


def train_default_models(
    out_dir: str | Path | None,
    config: DefaultModelsConfig | None = None,
    *,
    progress: StageProgress | None = None,
    keep_cohort: bool = False,
) -> Path:
    """Simulate the cohort, train the frame CNN and the three localisers, write the bundle into `out_dir`
    (None: `fusion.bundle.default_models_dir()`, replacing one there only once the new one is complete);
    returns the bundle.json path."""
    if out_dir is None:
        from ..fusion.bundle import default_models_dir

        out_dir = default_models_dir()
    config = config or DefaultModelsConfig()
    if config.subjects < 3:
        raise ConfigError(
            f"the default recipe needs at least 3 subjects (train, val, test), not {config.subjects}"
        )
    if not config.families:
        raise ConfigError("the default recipe needs at least one randomisation family to train on")
    from ..sim import list_families

    unknown = [f for f in (*config.families, *config.held_out_families) if f not in list_families()]
    if unknown:
        raise ConfigError(f"unknown randomisation families {unknown} (known: {', '.join(list_families())})")
    if set(config.families) & set(config.held_out_families):
        raise ConfigError("a held-out family cannot also be trained on")
    out = Path(out_dir)
    check_bundle_target(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # built beside the target under a fresh name, then renamed: a bundle is whole or absent, and no
    # other folder is touched
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.building-", dir=out.parent))

    def report(stage: str, done: int, total: int) -> None:
        if progress:
            progress(stage, done, total)

    try:
        bundle = _build(work, config, report)
        if not keep_cohort:
            shutil.rmtree(work / "cohort")
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    if out.exists():
        check_bundle_target(out)  # still only a bundle (nothing else was put there meanwhile)
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / out.name)
        os.replace(work, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(work, out)
    return out / bundle.name


def recipe_cohort(
    config: DefaultModelsConfig,
    family: str,
    subjects: int,
    out_dir: Path,
    progress: StageProgress | None = None,
) -> Path:
    """The recipe's SIMULATED Dataset-2-like cohort of one family in `out_dir` (deterministic for the
    recipe's seed: the same sessions every time); returns its manifest's path."""
    from ..sim.cohort import CohortSpec, simulate_cohort

    spec = CohortSpec(
        datasets=(2,), subjects={2: subjects}, setpoints_n=config.setpoints_n, speeds_mm_s=config.speeds_mm_s
    )
    return simulate_cohort(
        out_dir,
        spec=spec,
        seed=config.seed,
        frame_size=config.frame_size,
        progress=None if progress is None else lambda d, t: progress(f"simulating sessions ({family})", d, t),
        family=family,
    )


def _build(work: Path, config: DefaultModelsConfig, report: StageProgress) -> Path:
    """Everything of the bundle inside `work`; returns bundle.json's path."""

    def cohort(family: str, subjects: int) -> Path:
        return recipe_cohort(config, family, subjects, work / "cohort" / family, report)

    manifests = [cohort(f, config.subjects) for f in config.families]
    trained = train_models(manifests, work, config, report)
    (work / DESIGN_FILE).unlink()  # bundle.json records the design
    train_entries, _ = _entries(manifests, ("train",))
    ranges = ranges_of_sessions(e.path for e in train_entries["train"])  # what the localisers learnt from
    families: dict[str, Any] = {
        f: {"role": "trained on", "in_family_test": _per_family(trained, f)} for f in config.families
    }
    for family in config.held_out_families:
        scored = score_models(trained, [cohort(family, config.held_out_subjects)], config, report)
        families[family] = {"role": "held out (never trained on)", "test": scored.held_out}
    return write_bundle(
        work,
        localisers=trained.localisers,
        settings=config.signals,
        frame_cnn=trained.frame_cnn,
        design=trained.design,
        trained_on={
            "simulated": True,
            "description": f"{SIMULATED} sessions from {SIMULATOR} (Dataset-2-like cohorts of the "
            f"randomisation families {', '.join(config.families)}); not recordings of people",
            "recipe": config.to_dict(),
            "families": list(config.families),
            "subjects": trained.subjects,
            "sessions": trained.sessions,
            "held_out": trained.held_out,
            "held_out_by_family": families,
            "software": {"spinefuse": __version__, "torch": _torch_version()},
        },
        created_by="spinefuse train default",
        ranges=ranges,
    )


def _per_family(trained: TrainedModels, family: str) -> dict[str, Any]:
    """Held-out scores of the test sessions of one training family (ids carry the family's folder), with
    fusion by every design under `fusion_designs`."""
    return _family_scores(trained.test_scores, family) | {
        "fusion_designs": _family_scores(trained.design_scores, family)
    }


def _family_scores(test_scores: Mapping[Any, list[SessionScores]], family: str) -> dict[str, Any]:
    return {
        variant: summary([s for s in scores if s.session.startswith(f"{family}/")])
        for variant, scores in test_scores.items()
    }


def rescore_default_bundle(root: str | Path, report: StageProgress | None = None) -> Path:
    """Compute bundle.json's held-out level scores again for the bundle in `root`, made by this recipe with
    its defaults: its test recordings are simulated again (the recipe is deterministic for its seed; the
    session ids are checked against the record) and each is run through `analyze_session` with its defaults
    on the bundle loaded from `root` (`train.heldout`), as a user would. The weights, the calibration
    figures and the frame-CNN accuracy are kept; bundle.json is rewritten whole. Returns its path."""
    from ..fsutil import read_json
    from ..fusion.bundle import load_bundle

    doc_path = existing_bundle_document(root)
    root = doc_path.parent
    doc = read_json(doc_path, what="model bundle description")
    record = doc.get("trained_on") or {}
    config = DefaultModelsConfig()
    recipe = json.loads(json.dumps(config.to_dict(), default=str))
    if record.get("recipe") != recipe or doc.get("created_by") != "spinefuse train default":
        raise ConfigError(f"{root}: not a bundle of the default recipe with its default settings")
    bundle = load_bundle(root)
    with tempfile.TemporaryDirectory(prefix="spinefuse-rescore-") as tmp:
        manifests = [recipe_cohort(config, f, config.subjects, Path(tmp) / f) for f in config.families]
        tests = _entries(manifests, ("test",))[0]["test"]
        if [e.session_id for e in tests] != list(record["sessions"]["test"]):
            raise ConfigError(f"{root}: the recipe no longer simulates the test sessions it was scored on")
        scored = pipeline_scores(bundle, _recordings(tests), progress=report, designs=DESIGNS, removals=True)
        held = record["held_out"]
        held["scored_by"] = SCORED_BY
        for v, per in held["localisers"].items():
            per |= summary(scored.decoded[v], scored.raw[v])
        held |= _design_record(scored, bundle.design.name)
        for family in config.families:
            record["held_out_by_family"][family]["in_family_test"] = _family_scores(
                scored.decoded, family
            ) | {"fusion_designs": _family_scores(scored.designs, family)}
        for family in config.held_out_families:
            manifest = recipe_cohort(config, family, config.held_out_subjects, Path(tmp) / family)
            recordings = _recordings(_entries([manifest], ("all",))[0]["all"])
            found = pipeline_scores(bundle, recordings, designs=DESIGNS, removals=True)
            test = record["held_out_by_family"][family]["test"]
            test["scored_by"] = SCORED_BY
            for v, per in test["localisers"].items():
                per |= summary(found.decoded[v], found.raw[v])
            test |= _design_record(found, bundle.design.name)
    return write_json(doc_path, doc, default=str)


@dataclass
class TrainedModels:
    """What `train_models` made: checkpoints inside its folder, the subjects and sessions of each part,
    and the held-out scores (`held_out['localisers'][variant]`, per test session in `test_scores`)."""

    frame_cnn: Path
    localisers: dict[Method, Path]
    subjects: dict[str, list[str]]
    sessions: dict[str, list[str]]
    held_out: dict[str, Any]
    test_scores: dict[Method, list[SessionScores]]
    test_subjects: dict[str, str]
    """Test session → subject."""
    design: FusionDesign = field(default_factory=FusionDesign)
    """The fusion design chosen on the validation sequences (`train.designs`)."""
    design_scores: dict[str, list[SessionScores]] = field(default_factory=dict)
    """Fusion by every design on the test sessions, scored as `test_scores`."""
    removed: dict[str, InputRemoved] = field(default_factory=dict)
    """Per input: fusion against the other modality's localiser with that input taken out of the tests."""


def _entries(
    manifests: Sequence[Path], parts: Sequence[str]
) -> tuple[dict[str, list[ManifestSession]], dict[str, list[str]]]:
    """Dataset-2 sessions and subjects of each part ('train', 'val', 'test' splits, or 'all') of every
    manifest. Ids are prefixed with the cohort's folder name (the family's), since cohorts number their
    subjects alike."""
    sessions: dict[str, list[ManifestSession]] = {p: [] for p in parts}
    subjects: dict[str, list[str]] = {p: [] for p in parts}
    for path in manifests:
        manifest = read_manifest(path)
        prefix = f"{path.parent.name}/"
        for part in parts:
            ids = manifest.subjects(None if part == "all" else f"d2-{part}", 2)
            subjects[part] += [prefix + i for i in ids]
            sessions[part] += [
                replace(s, session_id=prefix + s.session_id, subject_id=prefix + s.subject_id)
                for s in manifest.sessions
                if s.subject_id in ids and s.dataset == 2
            ]
    return sessions, subjects


def _sequences(
    entries: Sequence[ManifestSession], frame_model: Any, config: DefaultModelsConfig, say: StageProgress
) -> list[Sequence1D]:
    out = []
    for done, entry in enumerate(entries, start=1):
        out.append(
            session_sequence(
                open_session(entry.path),
                frame_model,
                session_id=entry.session_id,
                subject_id=entry.subject_id,
                settings=config.signals,
            )
        )
        say("signals of the sessions", done, len(entries))
    return out


def _evaluate(path: Path, seqs: Sequence[Sequence1D]) -> LocaliserEvaluation:
    """Levels decoded under the anatomical order (and the raw argmax) with calibration, as analyze runs."""
    return evaluate_localiser(load_localiser(path), seqs)


def train_models(
    manifests: Sequence[Path],
    work: Path,
    config: DefaultModelsConfig,
    report: StageProgress | None = None,
    *,
    test_manifests: Sequence[Path] | None = None,
) -> TrainedModels:
    """The recipe's frame CNN and three localisers, trained on the 'd2-train' subjects of `manifests`,
    epochs chosen on their 'd2-val' subjects, and scored on their 'd2-test' subjects — or, when
    `test_manifests` are given, on every session of those (e.g. a randomisation family held out)."""

    def say(stage: str, done: int, total: int) -> None:
        if report:
            report(stage, done, total)

    own = ("train", "val") if test_manifests is not None else ("train", "val", "test")
    parts, subjects = _entries(manifests, own)
    if test_manifests is not None:
        extra, extra_subjects = _entries(test_manifests, ("all",))
        parts["test"], subjects["test"] = extra["all"], extra_subjects["all"]
    frames = {
        part: balanced(
            load_frames(parts[part], config.cnn.input_size), config.seed, config.cnn.max_frames_per_class
        )
        for part in ("train", "val")
    }
    cnn_run = train_model(
        frames["train"],
        frames["val"],
        config.cnn,
        work / "cnn",
        progress=lambda _label, d, t: say("training the frame CNN", d, t),
        label="default frame CNN",
    )
    assert cnn_run.checkpoint is not None
    cnn_path = work / "frame_cnn.safetensors"
    shutil.copy(cnn_run.checkpoint, cnn_path)
    shutil.copy(cnn_run.checkpoint.with_suffix(".json"), cnn_path.with_suffix(".json"))
    shutil.rmtree(work / "cnn")  # per-epoch states (with the optimiser) are not part of the bundle

    frame_model = load_frame_model(cnn_path)
    seqs = {part: _sequences(parts[part], frame_model, config, say) for part in ("train", "val")}
    localisers: dict[Method, Path] = {}
    runs: dict[str, Any] = {}
    for variant in TRUSTED_FIRST:

        def on_epoch(d: int, t: int, v: Method = variant) -> None:
            say(f"training the {METHOD_NAMES[v]} localiser", d, t)

        run = train_fusion(
            seqs["train"],
            seqs["val"],
            FusionTrainConfig(variant=variant, epochs=config.fusion_epochs, seed=config.seed),
            work / variant,
            progress=on_epoch,
            signals=config.signals,
            simulated=True,
        )
        assert run.checkpoint is not None
        localisers[variant] = run.checkpoint
        runs[variant] = {"best_epoch": run.best_epoch, "val_correct_levels": run.best_correct}
    design = _choose_design(work, seqs, config, say)
    write_json(work / DESIGN_FILE, design.to_dict())  # read back by runs reusing these checkpoints
    trained = TrainedModels(
        cnn_path,
        localisers,
        subjects,
        {part: [e.session_id for e in v] for part, v in parts.items()},
        {"frame_cnn_best_epoch": cnn_run.best_epoch, "frame_cnn_val_accuracy": cnn_run.val_accuracy},
        {},
        {},
        design=design,
    )
    scored = score_models(trained, [], config, say, entries=parts["test"])
    trained.held_out |= scored.held_out
    for name, run_doc in runs.items():
        trained.held_out["localisers"][name] |= run_doc
    trained.test_scores, trained.test_subjects = scored.test_scores, scored.test_subjects
    trained.design_scores, trained.removed = scored.design_scores, scored.removed
    return trained


def _choose_design(
    work: Path,
    seqs: dict[str, list[Sequence1D]],
    config: DefaultModelsConfig,
    say: StageProgress,
) -> FusionDesign:
    """Train the `early-dropout` network beside the localisers in `work`, then choose the fusion design on
    the validation sequences."""
    run = train_fusion(
        seqs["train"],
        seqs["val"],
        FusionTrainConfig(
            variant="fusion",
            epochs=config.fusion_epochs,
            seed=config.seed,
            modality_dropout=config.fusion_dropout,
        ),
        work / DROPOUT_CHECKPOINT,
        progress=lambda d, t: say("training the fusion localiser with modality dropout", d, t),
        signals=config.signals,
        simulated=True,
    )
    assert run.checkpoint is not None
    return choose_folder_design(work, seqs["val"])


def refit_design(work: Path, manifests: Sequence[Path], config: DefaultModelsConfig) -> FusionDesign:
    """The fusion design of the models `train_models` left in `work`, chosen again on the 'd2-val' subjects
    of `manifests` (the validation step alone: no network is trained); also written to its design file."""
    val = _entries(manifests, ("val",))[0]["val"]
    seqs = _sequences(val, load_frame_model(work / "frame_cnn.safetensors"), config, lambda *_: None)
    design = choose_folder_design(work, seqs)
    write_json(work / DESIGN_FILE, design.to_dict())
    return design


DESIGN_FILE = "fusion_design.json"
"""Where `train_models` records the chosen design beside its checkpoints."""


class ScoredModels(NamedTuple):
    """Held-out scores of a trained bundle's models on some sessions."""

    held_out: dict[str, Any]
    test_scores: dict[Method, list[SessionScores]]
    test_subjects: dict[str, str]
    design_scores: dict[str, list[SessionScores]]
    removed: dict[str, InputRemoved]


def score_models(
    trained: TrainedModels,
    manifests: Sequence[Path],
    config: DefaultModelsConfig,
    report: StageProgress | None = None,
    *,
    entries: Sequence[ManifestSession] | None = None,
) -> ScoredModels:
    """Frame accuracy and level scores of `trained` on every session of `manifests` (or on `entries`).

    Level scores come from `analyze_session` with its defaults (`train.heldout`): what a user gets from
    `spinefuse analyze` on those recordings. Calibration (reliability, ECE) is measured on the localisers'
    input sequences (`train.reliability`)."""
    say = report or (lambda _s, _d, _t: None)
    chosen = list(entries) if entries is not None else _entries(manifests, ("all",))[0]["all"]
    frames = balanced(
        load_frames(chosen, config.cnn.input_size), config.seed, config.cnn.max_frames_per_class
    )
    cnn_test = evaluate_checkpoint(trained.frame_cnn, frames)
    seqs = _sequences(chosen, load_frame_model(trained.frame_cnn), config, say)
    calibration = {v: _evaluate(path, seqs).calibration for v, path in trained.localisers.items()}
    bundle = training_bundle(
        trained.frame_cnn.parent,
        trained.frame_cnn,
        trained.localisers,
        config.signals,
        simulated=True,
        design=trained.design,
    )
    scored = pipeline_scores(bundle, _recordings(chosen), progress=say, designs=DESIGNS, removals=True)
    held_out = {
        "note": f"{SIMULATED} test subjects, never seen in training or in any choice (epochs are chosen on "
        "the validation subjects)",
        "scored_by": SCORED_BY,
        "frame_cnn_accuracy": cnn_test["accuracy"],
        "frame_cnn_frames": cnn_test["n"],
        "localisers": {
            v: summary(scored.decoded[v], scored.raw[v]) | {"calibration": calibration[v].summary()}
            for v in trained.localisers
        },
    } | _design_record(scored, trained.design.name)
    subjects = {e.session_id: e.subject_id for e in chosen}
    return ScoredModels(held_out, scored.decoded, subjects, scored.designs, scored.removed)


def _design_record(scored: PipelineScores, design: str) -> dict[str, Any]:
    """What bundle.json records of fusion by every design and with each input taken out."""
    return {
        "fusion_designs": {name: summary(scores) for name, scores in scored.designs.items()},
        "fusion_design": design,
        "one_input_removed": {m: r.summary() for m, r in scored.removed.items()},
    }


def _recordings(entries: Sequence[ManifestSession]) -> list[HeldOutRecording]:
    return [HeldOutRecording(e.path, e.session_id, e.subject_id) for e in entries]


def _torch_version() -> str:
    import torch

    return str(torch.__version__)

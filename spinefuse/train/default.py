"""The default model bundle, trained on the spot from a small simulated cohort.

No labelled public data exists, so the models `spinefuse analyze` uses out of the box are trained by the
project's own commands on SIMULATED sessions (Dataset-2-like: each subject scanned at 10 and 15 N,
20 mm/s, corruptions at the 'paper' rates) — minutes on a 2-core CPU, then cached. They are a working
default, not a clinical model: the bundle and every report made with it say what they were trained on,
including the held-out simulated subjects' scores. Train your own with `spinefuse train cnn` and
`spinefuse train fusion`, or this recipe with other settings, and pass `--models`.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..evaluate.levels import METHOD_NAMES
from ..fusion.bundle import write_bundle
from ..fusion.localiser import load_localiser
from ..fusion.ranges import ranges_of_sessions
from ..fusion.sequence import VARIANTS, Variant
from ..signals.settings import SignalSettings
from .cnn import CNNTrainConfig, evaluate_checkpoint, train_model
from .data import balanced, load_frames, read_manifest
from .fusion import FusionTrainConfig, train_fusion
from .fusion_study import load_sequences
from .reliability import evaluate_localiser

Progress = Callable[[str, int, int], None]
"""progress(stage, done, total)."""


@dataclass(frozen=True)
class DefaultModelsConfig:
    """The recipe of the default bundle (every field is recorded in bundle.json)."""

    subjects: int = 8
    setpoints_n: tuple[float, ...] = (10.0, 15.0)
    speeds_mm_s: tuple[float, ...] = (20.0,)
    frame_size: tuple[int, int] = (128, 96)
    seed: int = 0
    cnn: CNNTrainConfig = field(
        default_factory=lambda: CNNTrainConfig.quick(mode="random", epochs=4, max_frames_per_class=300)
    )
    fusion_epochs: int = 40
    signals: SignalSettings = field(default_factory=SignalSettings)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self) | {"signals": self.signals.to_dict()}


def train_default_models(
    out_dir: str | Path,
    config: DefaultModelsConfig | None = None,
    *,
    progress: Progress | None = None,
    keep_cohort: bool = False,
) -> Path:
    """Simulate the cohort, train the frame CNN and the three localisers, write the bundle into `out_dir`
    (replacing one there only once the new one is complete); returns the bundle.json path."""
    config = config or DefaultModelsConfig()
    if config.subjects < 3:
        raise ConfigError(
            f"the default recipe needs at least 3 subjects (train, val, test), not {config.subjects}"
        )
    out = Path(out_dir)
    work = out.with_name(f".{out.name}.building")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)  # built beside the target, then renamed: a bundle is whole or absent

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
        old = out.with_name(f".{out.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        out.rename(old)
        work.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        work.rename(out)
    return out / bundle.name


def _build(work: Path, config: DefaultModelsConfig, report: Progress) -> Path:
    """Everything of the bundle inside `work`; returns bundle.json's path."""
    from ..sim.cohort import CohortSpec, simulate_cohort

    spec = CohortSpec(
        datasets=(2,),
        subjects={2: config.subjects},
        setpoints_n=config.setpoints_n,
        speeds_mm_s=config.speeds_mm_s,
    )
    manifest_path = simulate_cohort(
        work / "cohort",
        spec=spec,
        seed=config.seed,
        frame_size=config.frame_size,
        progress=lambda d, t: report("simulating sessions", d, t),
    )
    manifest = read_manifest(manifest_path)
    split = {part: manifest.subjects(f"d2-{part}") for part in ("train", "val", "test")}
    entries = {part: [s for s in manifest.sessions if s.subject_id in ids] for part, ids in split.items()}
    ranges = ranges_of_sessions(s.path for s in entries["train"])  # what the localisers learn from

    frames = {
        part: balanced(
            load_frames(entries[part], config.cnn.input_size), config.seed, config.cnn.max_frames_per_class
        )
        for part in ("train", "val", "test")
    }
    cnn_run = train_model(
        frames["train"],
        frames["val"],
        config.cnn,
        work / "cnn",
        progress=lambda _label, d, t: report("training the frame CNN", d, t),
        label="default frame CNN",
    )
    assert cnn_run.checkpoint is not None
    cnn_path = work / "frame_cnn.safetensors"
    shutil.copy(cnn_run.checkpoint, cnn_path)
    shutil.copy(cnn_run.checkpoint.with_suffix(".json"), cnn_path.with_suffix(".json"))
    shutil.rmtree(work / "cnn")  # per-epoch states (with the optimiser) are not part of the bundle
    cnn_test = evaluate_checkpoint(cnn_path, frames["test"])

    seqs = load_sequences(
        manifest_path,
        cnn_path,
        2,
        lambda d, t: report("signals of the sessions", d, t),
        settings=config.signals,
    ).sequences
    localisers: dict[Variant, Path] = {}
    held_out: dict[str, Any] = {}
    for variant in VARIANTS:

        def on_epoch(d: int, t: int, v: Variant = variant) -> None:
            report(f"training the {METHOD_NAMES[v]} localiser", d, t)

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
        result = evaluate_localiser(load_localiser(run.checkpoint), seqs["test"])
        held_out[variant] = {
            "correct_levels": sum(s.n_correct for s in result.scores),
            "raw_correct_levels": sum(s.n_correct for s in result.raw_scores),
            "levels": sum(s.n_levels for s in result.scores),
            "best_epoch": run.best_epoch,
            "calibration": result.calibration.summary(),
        }
    return write_bundle(
        work,
        localisers=localisers,
        settings=config.signals,
        frame_cnn=cnn_path,
        trained_on={
            "simulated": True,
            "description": "SIMULATED sessions from spinefuse.sim (Dataset-2-like cohort); not recordings "
            "of people",
            "recipe": config.to_dict(),
            "subjects": split,
            "sessions": {part: [s.session_id for s in v] for part, v in entries.items()},
            "held_out": {"frame_cnn_accuracy": cnn_test["accuracy"], "localisers": held_out},
        },
        created_by="spinefuse train default",
        ranges=ranges,
    )

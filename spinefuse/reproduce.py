"""The paper's whole experiment on a SIMULATED cohort, resumable, into one results folder:

    data/        simulate Datasets 1, 2, 3 (`simulate_cohort`)     → data/cohort.manifest.json
    cnn/         frame-CNN study with CV (`run_cnn_study`)         → cnn/study.json (Tables II, III)
    fusion/      force / US / fusion MS-TCNs, optimal-parameter test → fusion/fusion.json (Table IV)
    bundle/      the best checkpoints as a bundle (`write_bundle`) → bundle/bundle.json
    cohort/      `run_cohort` on the Dataset 2 test sessions                   → cohort/run.json
    facet/       facet classifier training and evaluation (Dataset 3)          → facet/facets.json
    figures/     every table and figure (`figures.make_figures`)               → figures/index.md
    summary.md   our numbers beside the paper's, marked SIMULATED

`stages.json` logs each completed stage; a second call with the same configuration skips every stage whose
outputs are complete and runs again a stage that failed (a different configuration in the same folder is
refused, and so is a stages.json that cannot be read: `DocumentError`).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ClassVar

from .checks import check_option
from .config import Config
from .errors import ConfigError, DocumentError, SpinefuseError
from .fsutil import read_json, write_atomic
from .log import logger
from .notice import REPRODUCE_NOTICE, SIMULATED, SIMULATOR
from .paper import CV_FOLDS, TABLE_I, TABLE_II, table_i
from .progress import StageProgress
from .table import Table, markdown_table
from .train.cnn import CNNTrainConfig
from .train.fusion import FusionTrainConfig

STAGES = ("simulate", "cnn", "fusion", "bundle", "cohort", "facet", "figures", "summary")
STAGE_LOG = "stages.json"
OUTPUTS = {
    "simulate": "data/cohort.manifest.json",
    "cnn": "cnn/study.json",
    "fusion": "fusion/fusion.json",
    "bundle": "bundle/bundle.json",
    "cohort": "cohort/run.json",
    "facet": "facet/facets.json",
    "figures": "figures/index.md",
    "summary": "summary.md",
}


@dataclass(frozen=True)
class ReproduceConfig(Config):
    """Every setting of the experiment (defaults: the paper's, preset 'paper'; ``preset('paper',
    quick=True)``: ≤ 20 min on a 2-core CPU). Frozen; recorded in stages.json and summary.md (the preset's
    name under ``preset``, as stages.json has always recorded it)."""

    PRESETS: ClassVar[tuple[str, ...]] = ("paper",)
    DICT_RENAME: ClassVar[Mapping[str, str]] = {"preset_name": "preset"}

    preset_name: str = "paper"
    """The preset these settings started from (recorded as ``preset``)."""
    quick: bool = False
    seed: int = 0
    subjects: tuple[tuple[int, int], ...] = tuple((row.dataset, row.subjects) for row in TABLE_I)
    """(dataset, subjects) pairs: the paper's Table I."""
    setpoints_n: tuple[float, ...] = table_i(2).setpoints_n
    speeds_mm_s: tuple[float, ...] = table_i(2).speeds_mm_s
    frame_size: tuple[int, int] = (800, 600)
    workers: int = 1
    architectures: tuple[str, ...] = tuple(TABLE_II)
    """The paper's Table II architectures."""
    folds: int = CV_FOLDS
    cnn: CNNTrainConfig = field(default_factory=lambda: CNNTrainConfig(mode="random"))
    """Base CNN settings; without ImageNet weights (`cnn.imagenet`) only random init is trained."""
    fusion: FusionTrainConfig = field(default_factory=FusionTrainConfig)
    fusion_seeds: tuple[int, ...] = (0, 1, 2)
    facet: bool = True
    facet_cnn: CNNTrainConfig = field(default_factory=lambda: CNNTrainConfig(mode="random"))
    force_figures: bool = True

    @classmethod
    def preset(cls, name: str, *, quick: bool = False, **overrides: Any) -> ReproduceConfig:
        """The `paper` experiment (Table I's cohort), or with `quick` its ≤ 20 min version; `overrides`
        replace fields on top."""
        check_option("preset", name, cls.PRESETS)
        if not quick:
            return replace(cls(), **overrides)
        base = cls(
            quick=True,
            subjects=((1, 6), (2, 4), (3, 4)),
            setpoints_n=(2.0, 10.0, 15.0),
            speeds_mm_s=(20.0,),
            frame_size=(96, 72),
            architectures=("resnet18",),
            folds=2,
            cnn=CNNTrainConfig.preset("quick", mode="random"),
            fusion=FusionTrainConfig(epochs=25),
            fusion_seeds=(0,),
            facet_cnn=CNNTrainConfig.preset("quick", mode="random"),
        )
        return replace(base, **overrides)

    @property
    def modes(self) -> tuple[str, ...]:
        return ("random", "finetune", "last-layer") if self.cnn.imagenet else ("random",)

    def key(self) -> str:
        doc = self.to_dict() | {"workers": None}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def describe(self) -> str:
        n = ", ".join(f"Dataset {d}: {k}" for d, k in self.subjects)
        return (
            f"subjects ({n}); set points {', '.join(f'{f:g}' for f in self.setpoints_n)} N; speeds "
            f"{', '.join(f'{v:g}' for v in self.speeds_mm_s)} mm/s; frames {self.frame_size[0]}×"
            f"{self.frame_size[1]} px; CNN {', '.join(self.architectures)} × {', '.join(self.modes)}, "
            f"{self.folds}-fold CV, {self.cnn.epochs} epochs, input {self.cnn.input_size[0]}×"
            f"{self.cnn.input_size[1]}, ≤ {self.cnn.max_frames_per_class or 'all'} frames per class; fusion "
            f"{self.fusion.epochs} epochs × seeds {', '.join(map(str, self.fusion_seeds))}; facet "
            f"{'on' if self.facet else 'off'} ({self.facet_cnn.epochs} epochs)"
        )


@dataclass
class ReproduceResult:
    out_dir: Path
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    summary: Path | None = None
    wall_s: float = 0.0


def _write_text(path: Path, text: str) -> None:
    write_atomic(path, text)


class _Log:
    """stages.json: the configuration key and, per stage, when it completed, how long it took, its status."""

    def __init__(self, out: Path, config: ReproduceConfig) -> None:
        self.path = out / STAGE_LOG
        self.key = config.key()
        doc: dict[str, Any] = {}
        if self.path.exists():
            doc = read_json(self.path, what="stage log of spinefuse reproduce")
            if not isinstance(doc.get("stages", {}), dict) or not isinstance(doc.get("runs", []), list):
                raise DocumentError(
                    self.path, "corrupt", "not a stage log of reproduce ('stages' or 'runs' malformed)"
                )
            if doc.get("config_key") not in (None, self.key):
                raise ConfigError(
                    f"{out}: made with other settings (config key {doc.get('config_key')}, now {self.key}); "
                    "choose another --out or delete the folder"
                )
        self.doc: dict[str, Any] = {"config_key": self.key, "config": config.to_dict(), "stages": {}} | {
            k: v for k, v in doc.items() if k == "stages"
        }
        self.doc.setdefault("runs", doc.get("runs", []))

    def done(self, stage: str, out: Path) -> bool:
        """Whether `stage` completed (status 'ok' and its output there); a failed stage is run again."""
        entry = self.doc["stages"].get(stage)
        return isinstance(entry, dict) and entry.get("status") == "ok" and (out / OUTPUTS[stage]).is_file()

    def record(self, stage: str, seconds: float, status: str, error: str | None = None) -> None:
        self.doc["stages"][stage] = {
            "status": status,
            "completed": datetime.now(UTC).isoformat(timespec="seconds"),
            "seconds": round(seconds, 2),
            "error": error,
        }
        self.save()

    def save(self) -> None:
        _write_text(self.path, json.dumps(self.doc, indent=2, default=str) + "\n")


def reproduce(
    out_dir: str | Path, config: ReproduceConfig | None = None, *, progress: StageProgress | None = None
) -> ReproduceResult:
    """Run (or resume) every stage into `out_dir`; returns what ran, what was skipped and what failed.

    The facet stage is optional: should it fail (a `SpinefuseError`), the rest goes on and the summary
    says why. Any other stage's failure raises."""
    config = config or ReproduceConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = _Log(out, config)
    log.doc["runs"].append({"started": datetime.now(UTC).isoformat(timespec="seconds")})
    log.save()
    result = ReproduceResult(out)
    t0 = time.perf_counter()

    def report(what: str, done: int, total: int) -> None:
        if progress:
            progress(what, done, total)

    steps: dict[str, Callable[[], None]] = {
        "simulate": lambda: _simulate(out, config, report),
        "cnn": lambda: _cnn(out, config, report),
        "fusion": lambda: _fusion(out, config, report),
        "bundle": lambda: _bundle(out, config),
        "cohort": lambda: _cohort(out, config, report),
        "facet": lambda: _facet(out, config, report),
        "figures": lambda: _figures(out, config),
        "summary": lambda: _summary(out, config, log),
    }
    for stage in STAGES:
        if stage == "facet" and not config.facet:
            continue
        if stage != "summary" and log.done(stage, out):
            logger.info("reproduce: %s already complete, skipped", stage)
            result.skipped.append(stage)
            continue
        start = time.perf_counter()
        report(f"stage: {stage}", STAGES.index(stage), len(STAGES))
        if stage == "summary":
            log.record(stage, 0.0, "ok")  # so the summary lists itself
        try:
            steps[stage]()
        except SpinefuseError as exc:
            if stage != "facet":
                raise
            logger.warning("reproduce: the facet stage failed: %s", exc)
            log.record(stage, time.perf_counter() - start, "failed", str(exc))
            result.failed[stage] = str(exc)
            continue
        log.record(stage, time.perf_counter() - start, "ok")
        result.ran.append(stage)
    result.wall_s = time.perf_counter() - t0
    log.doc["runs"][-1] |= {"ran": result.ran, "skipped": result.skipped, "wall_s": round(result.wall_s, 2)}
    log.save()
    result.summary = out / OUTPUTS["summary"]
    return result


# --- stages ------------------------------------------------------------------------------------------


def _manifest(out: Path) -> Path:
    return out / OUTPUTS["simulate"]


def _simulate(out: Path, config: ReproduceConfig, report: StageProgress) -> None:
    from .sim.cohort import CohortSpec, simulate_cohort

    subjects = dict(config.subjects)
    spec = CohortSpec(
        datasets=tuple(sorted(subjects)),
        subjects=subjects,
        setpoints_n=config.setpoints_n,
        speeds_mm_s=config.speeds_mm_s,
    )
    simulate_cohort(
        out / "data",
        spec=spec,
        seed=config.seed,
        frame_size=config.frame_size,
        workers=config.workers,
        progress=lambda d, t: report("simulating sessions", d, t),
    )


def _cnn(out: Path, config: ReproduceConfig, report: StageProgress) -> None:
    from .studies.cnn import run_cnn_study

    run_cnn_study(
        _manifest(out),
        out / "cnn",
        architectures=config.architectures,
        modes=config.modes,  # type: ignore[arg-type]
        folds=config.folds,
        base=replace(config.cnn, seed=config.seed),
        dataset=1,
        progress=report,
        load_progress=lambda d, t: report("reading labelled frames", d, t),
    )


def _study_checkpoint(out: Path) -> Path:
    doc = read_json(out / OUTPUTS["cnn"], what="CNN study")
    return Path(doc["checkpoint"])


def _fusion(out: Path, config: ReproduceConfig, report: StageProgress) -> None:
    from .signals.settings import PAPER_PRESET, SignalSettings
    from .studies.fusion import load_sequences, run_fusion_study

    settings = SignalSettings.preset(PAPER_PRESET)
    data = load_sequences(
        _manifest(out),
        _study_checkpoint(out),
        2,
        lambda d, t: report("signals of the sessions", d, t),
        settings=settings,
        test_sessions="optimal",
    )
    run_fusion_study(
        data.sequences,
        out / "fusion",
        seeds=config.fusion_seeds,
        base=config.fusion,
        simulated=data.simulated,
        settings=settings,
        conditions=data.conditions,
        progress=report,
    )


def _copy_checkpoint(src: Path, dst: Path) -> Path:
    src = src.with_suffix(".safetensors")
    shutil.copy(src, dst.with_suffix(".safetensors"))
    shutil.copy(src.with_suffix(".json"), dst.with_suffix(".json"))
    return dst.with_suffix(".safetensors")


def _bundle(out: Path, config: ReproduceConfig) -> None:
    """The CNN study's final model and, per variant, the seed chosen on the validation subjects
    (`choose_seed`: most validation levels, then lowest validation loss); test scores play no part."""
    from .fusion.bundle import write_bundle
    from .signals.settings import PAPER_PRESET, SignalSettings
    from .studies.fusion import choose_seed

    fusion = read_json(out / OUTPUTS["fusion"], what="fusion study")
    validation = fusion.get("validation")
    if not isinstance(validation, dict) or set(validation) != set(fusion["checkpoints"]):
        raise ConfigError(
            f"{out / OUTPUTS['fusion']}: no validation scores per seed (written by an older spinefuse); "
            "delete the fusion folder and run again so that seeds are chosen on validation data"
        )
    root = out / "bundle"
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    cnn = _copy_checkpoint(_study_checkpoint(out), root / "frame_cnn")
    localisers: dict[Any, Path] = {}
    chosen: dict[str, str] = {}
    for variant, by_seed in fusion["checkpoints"].items():
        best = str(choose_seed({int(k): v for k, v in validation[variant].items()}))
        chosen[variant] = best
        localisers[variant] = _copy_checkpoint(Path(by_seed[best]), root / variant)
    write_bundle(
        root,
        localisers=localisers,
        settings=SignalSettings.preset(PAPER_PRESET),
        frame_cnn=cnn,
        trained_on={
            "simulated": True,
            "description": f"{SIMULATED} sessions from {SIMULATOR} (spinefuse reproduce); not people",
            "seeds": chosen,
            "seed_choice": "most validation levels correct, then lowest validation loss (fusion.json)",
            "config": config.to_dict(),
        },
        created_by="spinefuse reproduce",
    )


def _cohort(out: Path, config: ReproduceConfig, report: StageProgress) -> None:
    from .cohort import run_cohort

    run = run_cohort(
        _manifest(out),
        out / "bundle",
        out / "cohort",
        dataset=2,
        split="d2-test",
        progress=lambda _o, d, t: report("analysing the test sessions", d, t),
    )
    if run.failed:
        logger.warning("reproduce: %d session(s) failed in the cohort run", len(run.failed))


def _facet(out: Path, config: ReproduceConfig, report: StageProgress) -> None:
    from .facet.train import train_facet

    train_facet(_manifest(out), out / "facet", replace(config.facet_cnn, seed=config.seed), 3, report)


def _figures(out: Path, config: ReproduceConfig) -> None:
    from .figures import make_figures

    make_figures(out, out / "figures", force_figures=config.force_figures)


def _read(path: Path) -> dict[str, Any] | None:
    """A stage's output for the summary, or None (logged when the file is there but unreadable)."""
    try:
        doc: dict[str, Any] = read_json(path)
    except DocumentError as exc:
        if exc.reason != "missing":
            logger.warning("reproduce: summary leaves out %s", exc)
        return None
    return doc


def _summary(out: Path, config: ReproduceConfig, log: _Log) -> None:
    from .figures import table_facets, table_ii, table_iii, table_iv_result

    lines = [
        f"# spinefuse reproduce: {SIMULATED} results beside the paper's\n",
        REPRODUCE_NOTICE + "\n",
        f"Preset: {config.preset_name}{' (quick)' if config.quick else ''}. Settings: {config.describe()}.\n",
    ]
    if config.quick:
        lines.append(
            "Quick settings (`--quick`): far fewer subjects, small frames, short CNN and fusion training and "
            "one seed, so the numbers are noisy and well below what the full preset gives.\n"
        )
    study = _read(out / OUTPUTS["cnn"])
    if study:
        lines += [
            "## Frame CNN (Tables II, III)\n",
            table_ii(study).tables["md"],
            table_iii(study).tables["md"],
        ]
    fusion = _read(out / OUTPUTS["fusion"])
    if fusion:
        lines += ["## Level localisation (Table IV)\n", table_iv_result(fusion).tables["md"]]
    run = _read(out / OUTPUTS["cohort"])
    if run:
        lines.append(
            f"## Cohort run\n\nDataset 2 test sessions analysed with the reproduced bundle: "
            f"{run.get('counts')} (per-session reports under cohort/sessions/).\n"
        )
    facets = _read(out / OUTPUTS["facet"])
    facet_entry = log.doc["stages"].get("facet") or {}
    if facets and facets.get("table"):
        lines += ["## Facet planes\n", table_facets(facets).tables["md"]]
    elif facet_entry.get("status") == "failed":
        lines.append(
            f"## Facet planes\n\nNot reproduced: the facet stage failed ({facet_entry.get('error')}).\n"
        )
    elif not config.facet:
        lines.append("## Facet planes\n\nNot run (facet stage off).\n")
    lines.append("## Figures\n\nSee [figures/index.md](figures/index.md).\n")
    stages = Table(
        ("stage", "status", "seconds", "completed"),
        tuple(
            (stage, f"{entry['status']}", f"{entry['seconds']}", f"{entry['completed']}")
            for stage, entry in log.doc["stages"].items()
        ),
    )
    lines.append(f"## Stages\n\n{markdown_table(stages)}")
    _write_text(out / OUTPUTS["summary"], "\n".join(lines) + "\n")

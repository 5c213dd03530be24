"""Simulated cohorts mirroring the paper's Table I, written with a cohort manifest.

Preset 'paper' (corruptions on at the 'paper' rates):

| dataset | subjects | sessions | set point [N] | speed [mm/s] | splits (subjects) |
|---|---|---|---|---|---|
| 1 | 19 | one transverse scan each (frames for the CNN) | 2 | 20 | 12 train / 3 val / 4 test |
| 2 | 13 | 3 set points × 3 speeds each | 2, 10, 15 | 12, 20, 40 | 7 train / 2 val / 4 test |
| 3 | 19 | one paramedian-sagittal sweep per level | 2 | 5 | 12 train / 3 val / 4 test |

A randomisation family (`families.py`) may be given: subjects come from its anatomy ranges, each session
draws its randomisation from its own seed, and `family.json` beside the manifest records the ranges.

Subjects of different datasets are different simulated people. Each session's seed derives from the cohort
seed and the session's index, so a cohort is the same whatever the number of workers.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..checks import check_option
from ..config import Config
from ..errors import ConfigError
from ..fsutil import write_json
from ..notice import SIMULATED, SIMULATOR
from ..paper import SPLITS, table_i
from ..progress import CountProgress
from ..protocol import SWEEP_SETPOINT_N, SWEEP_SPEED_MM_S
from .anatomy import LEVELS, AnatomyRanges, Subject, sample_subject
from .corruptions import CorruptionRates
from .dynamics import ScanProtocol
from .families import get_family
from .family_ranges import Family
from .randomise import draw_session_config, session_rng
from .session import SimulationConfig, simulate_session

FAMILY_FILE = "family.json"
"""Written beside the manifest of a family's cohort: the family's name, description and ranges."""

PAPER_SPLITS = {table_i(dataset).subjects: split for dataset, split in SPLITS.items()}
"""Train/val/test subject counts of the paper by cohort size (`paper.SPLITS`; Datasets 1 and 3: 19
subjects; Dataset 2: 13)."""


@dataclass(frozen=True)
class SessionPlan:
    """One session to simulate: who, how, where, with which seed."""

    kind: str  # "scan" or "sweep"
    dataset: int
    subject: Subject
    protocol: ScanProtocol
    relative_path: str
    session_id: str
    seed: int
    level: str | None = None


@dataclass(frozen=True)
class CohortSpec(Config):
    """How many subjects per dataset, and the protocols of each."""

    datasets: tuple[int, ...] = (1, 2, 3)
    subjects: dict[int, int] | None = None
    setpoints_n: tuple[float, ...] = table_i(2).setpoints_n
    speeds_mm_s: tuple[float, ...] = table_i(2).speeds_mm_s

    PRESETS: ClassVar[tuple[str, ...]] = ("paper",)

    @classmethod
    def preset(
        cls, name: str, *, datasets: tuple[int, ...] = (1, 2, 3), subjects_per_dataset: int | None = None
    ) -> CohortSpec:
        """`paper`: Table I of the paper (19/13/19 subjects, its set points and speeds), for `datasets` and
        with `subjects_per_dataset` subjects in each when given."""
        check_option("cohort preset", name, cls.PRESETS)
        if subjects_per_dataset is not None and subjects_per_dataset < 1:
            raise ConfigError("--subjects must be at least 1")
        subjects = None if subjects_per_dataset is None else dict.fromkeys(datasets, subjects_per_dataset)
        return cls(datasets=tuple(datasets), subjects=subjects)

    def n_subjects(self, dataset: int) -> int:
        """The subjects of `dataset`: as given, else the paper's Table I count."""
        return (self.subjects or {}).get(dataset, table_i(dataset).subjects)


def plan_cohort(
    spec: CohortSpec, seed: int, anatomy: AnatomyRanges | None = None, salt: int | None = None
) -> list[SessionPlan]:
    """Every session of the cohort, in a fixed order; subjects drawn from `anatomy` (default: the original
    adult population). A `salt` (a family's `seed_salt`) gives other subjects and session seeds for the same
    cohort seed, so that two families' cohorts never share a simulated person."""
    root = np.random.SeedSequence(seed if salt is None else [seed, salt])
    subject_seeds, session_seeds = root.spawn(2)
    subject_rng = np.random.default_rng(subject_seeds)
    plans: list[SessionPlan] = []
    for dataset in spec.datasets:
        if dataset not in (1, 2, 3):
            raise ConfigError(f"dataset {dataset} is not one of the paper's datasets 1, 2, 3")
        for k in range(spec.n_subjects(dataset)):
            subject = sample_subject(subject_rng, f"D{dataset}-S{k + 1:02d}", ranges=anatomy)
            for protocol, name, level in _protocols(spec, dataset, subject):
                plans.append(
                    SessionPlan(
                        "sweep" if dataset == 3 else "scan",
                        dataset,
                        subject,
                        protocol,
                        f"dataset{dataset}/{subject.subject_id}/{name}.mcap",
                        f"{subject.subject_id}-{name}",
                        0,
                        level,
                    )
                )
    seeds = np.random.default_rng(session_seeds).integers(0, 2**31 - 1, len(plans))
    return [replace(p, seed=int(s)) for p, s in zip(plans, seeds, strict=True)]


def _protocols(
    spec: CohortSpec, dataset: int, subject: Subject
) -> list[tuple[ScanProtocol, str, str | None]]:
    if dataset == 1:
        f, v = table_i(1).setpoints_n[0], table_i(1).speeds_mm_s[0]
        return [(ScanProtocol(force_setpoint_n=f, speed_mm_s=v), f"scan-{f:g}N-{v:g}mms", None)]
    if dataset == 2:
        return [
            (ScanProtocol(force_setpoint_n=f, speed_mm_s=v), f"scan-{f:g}N-{v:g}mms", None)
            for f in spec.setpoints_n
            for v in spec.speeds_mm_s
        ]
    # the cohort's sweeps keep the scan's acceleration (ScanProtocol's default), as they always have
    sweep = ScanProtocol(force_setpoint_n=SWEEP_SETPOINT_N, speed_mm_s=SWEEP_SPEED_MM_S)
    return [(sweep, f"sweep-{level}", level) for level in LEVELS]


def subject_splits(subject_ids: Sequence[str], rng: np.random.Generator, prefix: str) -> dict[str, list[str]]:
    """Subject-level train/val/test splits (a subject is in exactly one): the paper's counts for its cohort
    sizes, otherwise about 60/15/25 % with at least one subject in each of val and test from 3 subjects."""
    ids = list(subject_ids)
    order = [ids[i] for i in rng.permutation(len(ids))]
    n = len(ids)
    if n in PAPER_SPLITS:
        n_train, n_val, _ = PAPER_SPLITS[n]
    elif n >= 3:
        n_test, n_val = max(1, round(0.25 * n)), max(1, round(0.15 * n))
        n_train = n - n_test - n_val
    else:  # one subject trains; a second one tests
        n_train, n_val = 1, 0
    return {
        f"{prefix}train": sorted(order[:n_train]),
        f"{prefix}val": sorted(order[n_train : n_train + n_val]),
        f"{prefix}test": sorted(order[n_train + n_val :]),
    }


def run_plan(
    plan: SessionPlan, out_dir: Path, base: SimulationConfig, family: Family | None = None
) -> dict[str, Any]:
    """Simulate one planned session (randomised by `family`, if given) and return its manifest entry."""
    path = out_dir / plan.relative_path
    path.parent.mkdir(parents=True, exist_ok=True)
    config = replace(base, protocol=plan.protocol)
    if family is not None:
        config = draw_session_config(
            family, plan.subject, config, session_rng(plan.seed), transverse=plan.kind != "sweep"
        )
    if plan.kind == "sweep":
        from .sweep import simulate_sweep

        assert plan.level is not None
        simulate_sweep(
            plan.subject,
            plan.level,
            path,
            config=config,
            seed=plan.seed,
            session_id=plan.session_id,
            dataset=plan.dataset,
        )
    else:
        simulate_session(
            plan.subject,
            path,
            config=config,
            seed=plan.seed,
            session_id=plan.session_id,
            dataset=plan.dataset,
        )
    entry: dict[str, Any] = {
        "session_id": plan.session_id,
        "subject_id": plan.subject.subject_id,
        "path": plan.relative_path,
        "dataset": plan.dataset,
        "force_setpoint_n": config.protocol.force_setpoint_n,
        "speed_mm_s": config.protocol.speed_mm_s,
    }
    return entry


def _run_one(args: tuple[SessionPlan, Path, SimulationConfig, Family | None]) -> dict[str, Any]:
    return run_plan(*args)


def simulate_cohort(
    out_dir: str | Path,
    *,
    spec: CohortSpec | None = None,
    seed: int = 0,
    frame_size: tuple[int, int] = (800, 600),
    corruptions: CorruptionRates | None = None,
    workers: int = 1,
    progress: CountProgress | None = None,
    family: str | Family | None = None,
) -> Path:
    """Simulate a cohort into `out_dir` and write `cohort.manifest.json`; returns the manifest's path.

    `family` (a name from `families.list_families()` or a `Family`) draws the subjects from its anatomy and
    randomises every session; the manifest records the family and its ranges."""
    spec = spec or CohortSpec()
    fam = None if family is None else get_family(family)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plans = plan_cohort(spec, seed, *((None, None) if fam is None else (fam.anatomy, fam.seed_salt)))
    base = SimulationConfig(
        frame_size=frame_size,
        corruptions=corruptions if corruptions is not None else CorruptionRates.preset("paper"),
    )
    entries: list[dict[str, Any]] = []
    jobs = [(p, out, base, fam) for p in plans]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for i, entry in enumerate(pool.map(_run_one, jobs), start=1):
                entries.append(entry)
                if progress:
                    progress(i, len(jobs))
    else:
        for i, job in enumerate(jobs, start=1):
            entries.append(_run_one(job))
            if progress:
                progress(i, len(jobs))
    manifest = _manifest(plans, entries, spec, seed, frame_size)
    if fam is not None:
        manifest["name"] = f"spinefuse simulated cohort, family {fam.name} (seed {seed})"
        manifest["description"] += f" Randomisation family {fam.name!r}: {fam.description}."
        write_json(out / FAMILY_FILE, {"seed": seed, **fam.describe()})
    return write_json(out / "cohort.manifest.json", manifest)


def _manifest(
    plans: list[SessionPlan],
    entries: list[dict[str, Any]],
    spec: CohortSpec,
    seed: int,
    frame_size: tuple[int, int],
) -> dict[str, Any]:
    subjects: dict[str, Subject] = {p.subject.subject_id: p.subject for p in plans}
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    splits: dict[str, list[str]] = {}
    for dataset in spec.datasets:
        ids = sorted({p.subject.subject_id for p in plans if p.dataset == dataset})
        splits.update(subject_splits(ids, rng, f"d{dataset}-"))
    return {
        "schema_version": 1,
        "name": f"spinefuse simulated cohort (seed {seed})",
        "description": (
            f"{SIMULATED} data from {SIMULATOR} mirroring Table I of the Force-Ultrasound Fusion paper "
            f"(datasets {', '.join(map(str, spec.datasets))}); frames {frame_size[0]}×{frame_size[1]} px. "
            "Not recordings of people."
        ),
        "subjects": [
            {
                "subject_id": s.subject_id,
                "bmi": s.bmi,
                "sex": s.sex,
                "simulated": True,
                "extra": {"muscularity": s.muscularity, "fat_mm": s.fat_mm},
            }
            for s in subjects.values()
        ],
        "sessions": entries,
        "splits": splits,
    }

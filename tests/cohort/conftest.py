"""A tiny simulated cohort (3 subjects, one 40×30-px session each) and one serial run of it, shared by the
cohort tests; `workspace` gives each test its own copy of both to change."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import NamedTuple

import pytest

from spinefuse.analyze import AnalyzeOptions
from spinefuse.cohort import CohortRun, run_cohort
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.signals.quality import SignalCheckConfig
from spinefuse.sim.cohort import CohortSpec, simulate_cohort

SPEC = CohortSpec(datasets=(2,), subjects={2: 3}, setpoints_n=(10.0,), speeds_mm_s=(20.0,))
"""Seed 0 draws BMIs 29.4, 22.1 and 29.1: both BMI groups."""
OPTIONS = AnalyzeOptions(
    scoring=ScoringConfig(threads=1), reliance=False, signal_check=SignalCheckConfig.preset("off")
)
"""One torch thread and no reliance passes: on a loaded 2-core machine that is several times faster. The
signal check measures but does not act: the tiny bundle's weak frame CNN can fail it, and these tests are
about cohorts, not the check (tests/signals/test_quality.py and tests/test_analyze.py test it)."""


class Cohort(NamedTuple):
    manifest: Path
    out: Path
    """A cohort run's folder."""
    run: CohortRun


@pytest.fixture(scope="session")
def options() -> AnalyzeOptions:
    return OPTIONS


@pytest.fixture(scope="session")
def cohort_manifest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return simulate_cohort(tmp_path_factory.mktemp("cohort"), spec=SPEC, frame_size=(40, 30), seed=0)


@pytest.fixture(scope="session")
def reference(cohort_manifest: Path, tiny_bundle: Path, tmp_path_factory: pytest.TempPathFactory) -> Cohort:
    """The whole cohort run once, serially in this process."""
    out = tmp_path_factory.mktemp("reference") / "out"
    run = run_cohort(cohort_manifest, tiny_bundle, out, options=OPTIONS, threads=1)
    assert run.counts == {"computed": 3, "cached": 0, "failed": 0}, [o.error for o in run.outcomes]
    return Cohort(cohort_manifest, out, run)


@pytest.fixture
def workspace(reference: Cohort, tmp_path: Path) -> Cohort:
    """Copies of the cohort's recordings and of the reference run's folder (file times kept)."""
    cohort = tmp_path / "cohort"
    shutil.copytree(reference.manifest.parent, cohort)
    out = tmp_path / "out"
    shutil.copytree(reference.out, out)
    return Cohort(cohort / reference.manifest.name, out, reference.run)

"""Simulated subjects and robotic scans: physics first, truth from the model, clearly labelled.

Domain randomisation comes in named families (`families.py`), so that a study can train on some and test on
one it never saw::

    from spinefuse.sim import list_families, simulate_family_cohort
    from spinefuse.sim.cohort import CohortSpec

    list_families()  # ('paper', 'invivo', 'phantom', 'lowcontrast', 'foreign-sensor', ...)
    manifest = simulate_family_cohort(
        "phantom", "out/phantom", seed=0, spec=CohortSpec(datasets=(1, 2)), frame_size=(256, 192)
    )

`simulate_family_cohort` writes the sessions, `cohort.manifest.json` (subject-level splits as for every
simulated cohort) and `family.json` (the family's ranges); each session's metadata records what its family
drew (`extra.randomisation`). `get_family(name)` gives a `Family` with its ranges; `simulate_cohort(...,
family=...)` and `spinefuse simulate session|cohort --family NAME` do the same. The family `paper` is the
unrandomised simulator, byte for byte.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ..progress import CountProgress
from .families import FAMILIES, get_family, list_families
from .family_ranges import Family

if TYPE_CHECKING:
    from .cohort import CohortSpec
    from .corruptions import CorruptionRates

__all__ = ["FAMILIES", "Family", "get_family", "list_families", "simulate_family_cohort"]


def simulate_family_cohort(
    family: str | Family,
    out_dir: str | Path,
    *,
    seed: int = 0,
    spec: CohortSpec | None = None,
    frame_size: tuple[int, int] = (256, 192),
    corruptions: CorruptionRates | None = None,
    workers: int = 1,
    progress: CountProgress | None = None,
) -> Path:
    """Simulate a cohort of `family` into `out_dir` (see `cohort.simulate_cohort`); returns the manifest's
    path. `corruptions` defaults to the 'paper' rates."""
    from .cohort import simulate_cohort

    return simulate_cohort(
        out_dir,
        spec=spec,
        seed=seed,
        frame_size=frame_size,
        corruptions=corruptions,
        workers=workers,
        progress=progress,
        family=get_family(family),
    )

"""Running the unseen-families study: each family's held-out cohort planned at the paper's optimal
parameters, simulated (cached per recording) and analysed with the bundle, session by session."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from ...config import Config
from ...errors import ConfigError
from ...fsutil import CacheStamp, cached
from ...log import logger
from ...progress import StageProgress
from .outcomes import SessionOutcome, describe_randomisation, session_outcome
from .study import UnseenStudy, bundle_info

if TYPE_CHECKING:
    from ...sim.cohort import SessionPlan
    from ...sim.family_ranges import Family
    from ...sim.session import SimulationConfig


def optimal_plans(family: str, seed: int, subjects: int) -> list[Any]:
    """The sessions of a Dataset-2-like cohort of `family` with `subjects` subjects at the paper's optimal
    parameters: one per subject (its BMI's set point, 20 mm/s). Seeds and subjects are those of the full
    cohort (`sim.cohort.plan_cohort`), so a session is the one `simulate_family_cohort` would write."""
    from ...protocol import HIGH_SETPOINT_N, LOW_SETPOINT_N, OPTIMAL_SPEED_MM_S, is_optimal
    from ...sim import get_family
    from ...sim.cohort import CohortSpec, plan_cohort

    if subjects < 1:
        raise ConfigError(f"the test cohort needs at least one subject, not {subjects}")
    fam = get_family(family)
    spec = CohortSpec(
        datasets=(2,),
        subjects={2: subjects},
        setpoints_n=(LOW_SETPOINT_N, HIGH_SETPOINT_N),
        speeds_mm_s=(OPTIMAL_SPEED_MM_S,),
    )
    plans = plan_cohort(spec, seed, *((None, None) if fam.draws_nothing else (fam.anatomy, fam.seed_salt)))
    return [p for p in plans if is_optimal(p.subject.bmi, p.protocol.force_setpoint_n, p.protocol.speed_mm_s)]


@dataclass(frozen=True)
class UnseenConfig(Config):
    """Settings of the study (recorded in the report, tuples as lists)."""

    DICT_LISTS: ClassVar[bool] = True

    families: tuple[str, ...] = ()
    """Families to evaluate; empty: every family (`sim.list_families()`)."""
    subjects: int = 3
    seed: int = 1000
    frame_size: tuple[int, int] = (128, 96)
    low_confidence: float = 0.5


def recording_parts(plan: SessionPlan, base: SimulationConfig, family: Family) -> dict[str, Any]:
    """What a simulated recording of the study is made from (its cache key): the planned session (subject,
    protocol, session seed: how the cohort seed and subject count act on it), the simulation settings
    (frame size, corruptions) and the family's ranges."""
    from ... import __version__

    return {
        "what": "unseen-study recording",
        "plan": plan,
        "simulation": base,
        "family": family.describe(),
        "randomised": not family.draws_nothing,
        "spinefuse": __version__,
    }


def _recording(plan: SessionPlan, out: Path, base: SimulationConfig, family: Family) -> Path:
    """The recording of `plan` under `out`: reused when its cache key (`recording_parts`, beside it) matches,
    simulated (again) otherwise."""
    from ...sim.cohort import run_plan

    path = out / plan.relative_path

    def simulate() -> Path:
        run_plan(plan, out, base, None if family.draws_nothing else family)
        return path

    stamp = CacheStamp(path, recording_parts(plan, base, family))
    return cached(stamp, simulate, lambda: path, what=f"{family.name} {plan.session_id}")


def run_unseen_study(
    bundle_dir: str | Path,
    config: UnseenConfig | None = None,
    *,
    work_dir: str | Path | None = None,
    progress: StageProgress | None = None,
    on_family: Callable[[UnseenStudy], object] | None = None,
) -> UnseenStudy:
    """Simulate each family's held-out cohort into `work_dir` (a temporary folder when None), analyse every
    session with the bundle in `bundle_dir` (no reliance passes) and collect the outcomes.

    `on_family` is called with the study so far after each family (e.g. to write the report as it grows).
    Refuses a cohort seed equal to the bundle's training seed for a family the bundle was trained on (its
    subjects would be the training subjects)."""
    from ...analyze import AnalyzeOptions, analyze_session
    from ...fusion.bundle import load_bundle
    from ...sim import get_family, list_families
    from ...sim.corruptions import CorruptionRates
    from ...sim.session import SimulationConfig
    from ..fusion import describe_conditions

    config = config or UnseenConfig()
    families = config.families or list_families()
    for name in families:
        get_family(name)  # unknown names fail before anything runs
    bundle = load_bundle(bundle_dir)
    info = bundle_info(bundle)
    train_seed = info.recipe.get("seed")
    clash = [f for f in families if f in info.families and get_family(f).draws_nothing]
    if clash and train_seed == config.seed:
        raise ConfigError(
            f"cohort seed {config.seed} is the bundle's training seed: family {clash[0]!r} would test on the "
            "training subjects; choose another --seed"
        )
    base = SimulationConfig(frame_size=config.frame_size, corruptions=CorruptionRates.preset("paper"))
    options = AnalyzeOptions(reliance=False)
    results: dict[str, list[SessionOutcome]] = {}

    def study() -> UnseenStudy:
        return UnseenStudy(
            families=dict(results),
            bundle=info,
            settings=config.to_dict() | {"analyze": options.to_dict()},
            descriptions={name: get_family(name).description for name in families},
            low_confidence=config.low_confidence,
            planned=tuple(families),
        )

    with tempfile.TemporaryDirectory(prefix="spinefuse-unseen-") as tmp:
        root = Path(work_dir) if work_dir is not None else Path(tmp)
        for k, name in enumerate(families):
            fam = get_family(name)
            plans = optimal_plans(name, config.seed, config.subjects)
            out = root / name
            outcomes: list[SessionOutcome] = []
            for i, plan in enumerate(plans):
                if progress:
                    progress(f"{name}: simulating and analysing", i, len(plans))
                path = _recording(plan, out, base, fam)
                start = time.perf_counter()
                analysis = analyze_session(path, bundle, options)
                elapsed = time.perf_counter() - start
                metadata = analysis.session.get("metadata") or {}
                conditions = ", ".join(
                    c for c in (describe_conditions(metadata), describe_randomisation(metadata)) if c
                )
                outcomes.append(session_outcome(analysis, name, conditions, round(elapsed, 2)))
                logger.info("%s %s analysed in %.1f s", name, plan.session_id, elapsed)
            results[name] = outcomes
            if progress:
                progress(f"{name}: done", k + 1, len(families))
            if on_family:
                on_family(study())
    return study()


__all__ = ["UnseenConfig", "optimal_plans", "recording_parts", "run_unseen_study"]

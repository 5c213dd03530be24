"""Running the study: the held-out cohort's plan (one optimal session per subject, seeded as the full
cohort) and one small run end to end."""

from __future__ import annotations

from pathlib import Path

import pytest

from spinefuse.protocol import is_optimal
from spinefuse.studies.unseen.run import UnseenConfig, optimal_plans, run_unseen_study


def test_optimal_plans_one_per_subject_from_the_full_cohort() -> None:
    from spinefuse.sim import get_family
    from spinefuse.sim.cohort import CohortSpec, plan_cohort

    plans = optimal_plans("foreign-sensor", seed=7, subjects=4)
    assert len(plans) == 4 and len({p.subject.subject_id for p in plans}) == 4
    assert all(is_optimal(p.subject.bmi, p.protocol.force_setpoint_n, p.protocol.speed_mm_s) for p in plans)
    fam = get_family("foreign-sensor")
    spec = CohortSpec(datasets=(2,), subjects={2: 4}, setpoints_n=(10.0, 15.0), speeds_mm_s=(20.0,))
    full = {p.session_id: p.seed for p in plan_cohort(spec, 7, fam.anatomy, fam.seed_salt)}
    assert all(full[p.session_id] == p.seed for p in plans)
    assert {p.seed for p in plans} != {p.seed for p in optimal_plans("paper", seed=7, subjects=4)}


def test_run_end_to_end(tiny_bundle: Path, tmp_path: Path) -> None:
    config = UnseenConfig(families=("foreign-sensor",), subjects=1, seed=11, frame_size=(48, 36))
    study = run_unseen_study(tiny_bundle, config, work_dir=tmp_path)
    (session,) = study.families["foreign-sensor"]
    assert session.convention is not None and session.convention.truth == "applied"
    n = len(next(iter(session.methods.values())).scores.levels)
    assert n >= 3 and all(o.scores.n_levels == n for o in session.methods.values())
    assert study.unseen() == ["foreign-sensor"] and study.bundle.families == ("paper",)
    with pytest.raises(Exception, match="training seed"):
        run_unseen_study(
            tiny_bundle, UnseenConfig(families=("paper",), subjects=1, seed=4), work_dir=tmp_path
        )

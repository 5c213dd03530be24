"""Simulated cohorts: the manifest, subject-level splits, determinism across worker counts, validity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spinefuse.io.validate import validate_recording
from spinefuse.schema import validate_document
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.cohort import CohortSpec, plan_cohort, simulate_cohort, subject_splits
from spinefuse.sim.session import SimulationConfig
from spinefuse.sim.sweep import SWEEP_PROTOCOL, simulate_sweep


def test_paper_plan_mirrors_table_one() -> None:
    plans = plan_cohort(CohortSpec(), seed=0)
    by_dataset = {d: [p for p in plans if p.dataset == d] for d in (1, 2, 3)}
    assert len({p.subject.subject_id for p in by_dataset[1]}) == 19 and len(by_dataset[1]) == 19
    assert len({p.subject.subject_id for p in by_dataset[2]}) == 13 and len(by_dataset[2]) == 13 * 9
    assert len(by_dataset[3]) == 19 * 5
    assert {(p.protocol.force_setpoint_n, p.protocol.speed_mm_s) for p in by_dataset[1]} == {(2.0, 20.0)}
    assert {(p.protocol.force_setpoint_n, p.protocol.speed_mm_s) for p in by_dataset[2]} == {
        (f, v) for f in (2.0, 10.0, 15.0) for v in (12.0, 20.0, 40.0)
    }
    assert {(p.protocol.force_setpoint_n, p.protocol.speed_mm_s) for p in by_dataset[3]} == {(2.0, 5.0)}
    assert all(20.0 <= p.subject.bmi <= 30.0 for p in plans)
    assert len({p.seed for p in plans}) == len(plans)


@pytest.mark.parametrize("n", [3, 5, 13, 19])
def test_splits_are_subject_level_and_cover_everyone(n: int) -> None:
    ids = [f"S{i}" for i in range(n)]
    splits = subject_splits(ids, np.random.default_rng(1), "d2-")
    members = [s for group in splits.values() for s in group]
    assert sorted(members) == sorted(ids)  # each subject exactly once
    assert len(splits["d2-test"]) >= 1 and len(splits["d2-val"]) >= 1
    if n == 13:
        assert [len(splits[k]) for k in ("d2-train", "d2-val", "d2-test")] == [7, 2, 4]


def test_small_cohort_is_valid_and_the_same_with_two_workers(tmp_path: Path) -> None:
    spec = CohortSpec(datasets=(2,), subjects={2: 2}, setpoints_n=(10.0,), speeds_mm_s=(20.0, 40.0))
    one = simulate_cohort(tmp_path / "one", spec=spec, seed=5, frame_size=(32, 24), workers=1)
    two = simulate_cohort(tmp_path / "two", spec=spec, seed=5, frame_size=(32, 24), workers=2)
    manifest = json.loads(one.read_text())
    assert validate_document(manifest, "manifest") == []
    assert "SIMULATED" in manifest["description"]
    assert len(manifest["sessions"]) == 4
    for entry in manifest["sessions"]:
        a, b = one.parent / entry["path"], two.parent / entry["path"]
        assert a.read_bytes() == b.read_bytes()
        report = validate_recording(a)
        assert report.ok, report.problems
        assert report.session is not None and report.session.metadata["dataset"] == 2
    assert json.loads(two.read_text()) == manifest


def test_sweep_labels_the_facets_of_its_level(tmp_path: Path) -> None:
    subject = sample_subject(np.random.default_rng(3), "S3")
    config = SimulationConfig(protocol=SWEEP_PROTOCOL, frame_size=(48, 40))
    result = simulate_sweep(subject, "L3", tmp_path / "sweep.mcap", config=config, seed=2, half_width_mm=35.0)
    report = validate_recording(result.path)
    assert report.ok, report.problems
    session = report.session
    assert session is not None and session.labels is not None and session.pose is not None
    l3 = next(v for v in subject.vertebrae if v.level == "L3")
    facets = {f.side: f for f in session.labels.facets}
    assert facets["right"].position_mm == pytest.approx(35.0 - l3.facet_offset_mm, abs=1e-3)
    assert facets["left"].position_mm == pytest.approx(35.0 + l3.facet_offset_mm, abs=1e-3)
    p = session.pose.position_m
    travel = np.linalg.norm(p - p[0], axis=1) * 1e3
    at_left = np.interp(facets["left"].t_ns, session.pose.t_ns, travel)
    assert at_left == pytest.approx(facets["left"].position_mm, abs=1.0)
    assert session.metadata["probe"]["orientation"] == "paramedian-sagittal"
    assert travel.max() == pytest.approx(70.0, abs=1.0)


def test_an_unknown_corruption_preset_is_a_config_error() -> None:
    from spinefuse.errors import ConfigError
    from spinefuse.sim.corruptions import CorruptionRates

    assert CorruptionRates.preset("none") == CorruptionRates()
    with pytest.raises(ConfigError, match=r"^unknown corruption preset 'lots' \(one of none, paper\)$"):
        CorruptionRates.preset("lots")

"""A simulated capture: its file passes `spinefuse validate`, streams at the expected rates, the force held at
the set point, the simulator's truth as labels; the paramedian sweep phase."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from spinefuse.errors import SchemaError
from spinefuse.facet import frame_positions, locate_facets
from spinefuse.io import Session, open_session
from spinefuse.io.validate import validate_recording
from spinefuse.models.scoring import FrameScores
from spinefuse.robot import (
    CaptureProtocol,
    Recorder,
    SafetyLimits,
    SimBackend,
    SimBackendConfig,
    capture_metadata,
    run_capture,
    sweep_at,
)

LENGTH_MM = 90.0


@pytest.fixture(scope="module")
def captured(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SimBackend, CaptureProtocol]:
    out = tmp_path_factory.mktemp("capture") / "session.mcap"
    sim = SimBackend.for_bmi(
        24.0, seed=3, config=SimBackendConfig(frame_size=(64, 48), home_clearance_mm=15.0)
    )
    start = sim.position_over(0.0, clearance_mm=10.0)
    protocol = CaptureProtocol.for_bmi(
        24.0,
        (float(start[0]), float(start[1]), float(start[2])),
        scan_direction=(0.0, 1.0, 0.0),
        length_mm=LENGTH_MM,
        approach_speed_mm_s=20.0,
    )
    assert run_capture(sim, protocol, SafetyLimits(), out) == out
    return out, sim, protocol


@pytest.fixture(scope="module")
def session(captured: tuple[Path, SimBackend, CaptureProtocol]) -> Session:
    return open_session(captured[0])


def test_the_capture_passes_validate(captured: tuple[Path, SimBackend, CaptureProtocol]) -> None:
    report = validate_recording(captured[0])
    assert [p for p in report.problems if p.severity == "error"] == []
    assert report.ok
    assert report.problems == []  # not even a warning: no gaps, no duplicates, labelled
    assert sorted(p.name for p in captured[0].parent.iterdir()) == ["session.mcap"]  # no partial file


def test_streams_come_at_the_expected_rates(session: Session) -> None:
    rates = {s.role: s.rate_hz for s in session.streams}
    assert rates["pose"] == pytest.approx(100.0, rel=0.02)
    assert rates["wrench"] == pytest.approx(500.0, rel=0.02)
    assert rates["frames"] == pytest.approx(30.0, rel=0.02)
    assert session.frames is not None and session.frames[0].image.shape == (48, 64)
    assert session.pose is not None and session.pose.frame_id == "base"
    assert session.wrench is not None and session.wrench.frame_id == "ft_sensor"
    # the recording is the settle, the scan and the hold: about 1 + 90/20 + ramps + 0.5 s
    assert 6.0 < session.duration_s < 7.5
    travel_mm = float(np.linalg.norm(session.pose.position_m[-1] - session.pose.position_m[0])) * 1e3
    assert travel_mm == pytest.approx(LENGTH_MM, abs=0.5)


def test_the_force_is_held_at_the_set_point(session: Session) -> None:
    assert session.metadata["force_setpoint_n"] == 15.0  # BMI 24: the paper's 15 N
    assert session.wrench is not None and session.pose is not None
    # contact reads as −z in the sensor frame (the force of the patient on the probe)
    contact = -session.wrench.force_n[:, 2]
    t = session.wrench.t_ns
    moving = (t > session.pose.t_ns[0] + 1.5e9) & (t < session.pose.t_ns[-1] - 1.0e9)
    assert abs(float(np.mean(contact[moving])) - 15.0) < 0.5
    assert float(np.std(contact[moving])) < 0.6
    assert float(np.max(np.abs(contact[moving] - 15.0))) < 2.5
    measured = session.metadata["extra"]["measured"]
    assert measured["force_mean_n"] == pytest.approx(15.0, abs=0.5)
    assert measured["cruise_speed_mm_s"] == pytest.approx(20.0, abs=0.3)


def test_metadata_and_labels_follow_the_schema(
    session: Session, captured: tuple[Path, SimBackend, CaptureProtocol]
) -> None:
    _, sim, _ = captured
    meta = session.metadata
    assert meta["simulated"] is True and meta["simulator"]["name"] == "spinefuse.sim"
    assert (meta["subject_id"], meta["bmi"], meta["speed_mm_s"]) == ("SIM-01", 24.0, 20.0)
    assert meta["probe"]["orientation"] == "transverse" and meta["scan_direction"] == "cranial"
    assert meta["recorded_at"].startswith("20") and meta["recorded_at"].endswith("+00:00")
    assert meta["extra"]["capture"]["protocol"]["length_mm"] == LENGTH_MM
    assert meta["extra"]["capture"]["safety_limits"]["max_force_n"] == 25.0
    assert session.labels is not None
    levels = session.labels.levels
    assert [lv.level for lv in levels] == [v.level for v in sim.subject.vertebrae[: len(levels)]]
    assert len(levels) >= 1
    assert session.pose is not None
    s0_mm = (session.pose.position_m[0][1] - sim.position_over(0.0)[1]) * 1e3
    for lv, v in zip(levels, sim.subject.vertebrae, strict=False):
        assert lv.start_mm == pytest.approx(v.start_mm - s0_mm, abs=0.01)
        assert 0.0 <= lv.start_mm < lv.end_mm <= LENGTH_MM
        assert lv.start_ns is not None and lv.end_ns is not None
        assert session.pose.t_ns[0] <= lv.start_ns < lv.end_ns <= session.pose.t_ns[-1]


def test_a_recorder_refuses_metadata_that_breaks_the_schema(tmp_path: Path) -> None:
    out = tmp_path / "bad.mcap"
    recorder = Recorder(out, {"schema_version": 1, "subject_id": "S1", "bmi": 500.0})
    with pytest.raises(SchemaError, match="bmi"):
        recorder.close()
    assert list(tmp_path.iterdir()) == []


def _sweep_protocol(sim: SimBackend, **overrides: Any) -> CaptureProtocol:
    """The protocol of the sweep tests: started 10 mm above the scan's start, quick approach and turn."""
    start = sim.position_over(0.0, clearance_mm=10.0)
    return CaptureProtocol.for_bmi(
        sim.subject.bmi,
        (float(start[0]), float(start[1]), float(start[2])),
        length_mm=200.0,
        approach_speed_mm_s=40.0,
        turn_rate_deg_s=30.0,
        settle_s=0.5,
        sweep_speed_mm_s=20.0,
        **overrides,
    )


def test_the_paramedian_sweep_at_a_level(tmp_path: Path, make_sim: Callable[..., Any]) -> None:
    sim: SimBackend = make_sim()
    level = sim.subject.vertebrae[2]  # L3
    protocol = _sweep_protocol(sim, sweep_half_width_mm=25.0)
    limits = SafetyLimits()
    metadata = capture_metadata(sim.info, protocol, limits, kind="sweep", recorded_ns=sim.now_ns())
    metadata["sweep_id"] = f"facet-{level.level}"
    recorder = Recorder(tmp_path / "sweep.mcap", metadata, expect_labels=True)
    over_level = sim.position_over(level.centre_mm, clearance_mm=10.0)
    line = sweep_at(sim, over_level, protocol, limits, recorder)
    path = recorder.close()

    assert validate_recording(path).ok
    session = open_session(path)
    assert session.metadata["probe"]["orientation"] == "paramedian-sagittal"
    assert session.metadata["force_setpoint_n"] == 2.0
    assert line.travelled_mm == pytest.approx(50.0, abs=0.5)
    # the probe turned 90° about its axis: its y axis now runs across the back, the sweep along that line,
    # from the subject's right to the left (as recorded)
    assert session.pose is not None
    y_axis = Rotation.from_quat(session.pose.orientation_xyzw[len(session.pose) // 2]).as_matrix()[:, 1]
    assert abs(float(y_axis @ sim.spine_direction)) < np.radians(0.11)  # turned to within 0.1°
    assert abs(float(line.direction @ y_axis)) == pytest.approx(1.0, abs=2e-6)
    np.testing.assert_allclose(line.direction, sim.left_direction, atol=1e-9)
    travel = session.pose.position_m[-1] - session.pose.position_m[0]
    assert float(travel @ sim.left_direction) * 1e3 == pytest.approx(50.0, abs=1.0)
    assert session.metadata["sweep_first_side"] == "right"
    assert session.metadata["scan_direction"].startswith("right to left")
    centre = session.pose.position_m[len(session.pose) // 2]
    assert (centre - over_level)[:2] @ sim.spine_direction[:2] == pytest.approx(0.0, abs=1e-3)
    # contact force at the sweep's light set point
    assert session.wrench is not None
    assert abs(float(np.median(-session.wrench.force_n[:, 2])) - 2.0) < 0.3
    # the truth: both facet planes of L3, 2 × facet offset apart
    assert session.labels is not None
    facets = session.labels.facets
    assert {f.level for f in facets} == {level.level} and {f.side for f in facets} == {"left", "right"}
    positions = sorted(f.position_mm for f in facets if f.position_mm is not None)
    assert positions[1] - positions[0] == pytest.approx(2 * level.facet_offset_mm, abs=0.1)
    assert session.frames is not None
    assert float(np.mean(session.frames[len(session.frames) // 2].image)) > 5.0  # in contact: an image


def _oracle_facet_scores(session: Session, sim: SimBackend, level_index: int) -> FrameScores:
    """Facet probability of each frame from the simulated anatomy, blind to the sides: a bump of 2 mm
    around either facet joint of the level, by where the probe was across the back."""
    assert session.frames is not None
    vertebra = sim.subject.vertebrae[level_index]
    t = session.frames.t_ns
    _, base = frame_positions(session, t)
    lateral_mm = (base - sim.position_over(vertebra.centre_mm, clearance_mm=0.0)) @ sim.left_direction * 1e3
    offset = vertebra.facet_offset_mm
    p = np.maximum(
        np.exp(-0.5 * ((lateral_mm - offset) / 2.0) ** 2), np.exp(-0.5 * ((lateral_mm + offset) / 2.0) ** 2)
    )
    p = np.where(np.isfinite(p), p, 0.0)
    return FrameScores(t, p, t, 1, {}, {})


@pytest.mark.parametrize("first_side", ["right", "left"])
def test_a_captured_sweep_gives_each_facet_on_its_side(
    tmp_path: Path, make_sim: Callable[..., Any], first_side: str
) -> None:
    """The capture records which side its sweep crosses first, and the facet detection names the planes by
    it: the left plane lies on the subject's left (simulated truth) and matches the left label."""
    sim: SimBackend = make_sim()
    level = sim.subject.vertebrae[2]  # L3
    protocol = _sweep_protocol(sim, sweep_first_side=first_side)
    limits = SafetyLimits()
    metadata = capture_metadata(sim.info, protocol, limits, kind="sweep", recorded_ns=sim.now_ns())
    recorder = Recorder(tmp_path / "sweep.mcap", metadata, expect_labels=True)
    line = sweep_at(sim, sim.position_over(level.centre_mm, clearance_mm=10.0), protocol, limits, recorder)
    session = open_session(recorder.close())
    assert session.metadata["sweep_first_side"] == first_side
    toward_left = float(line.direction @ sim.left_direction)
    assert toward_left == pytest.approx(1.0 if first_side == "right" else -1.0, abs=1e-9)

    found = locate_facets(session, _oracle_facet_scores(session, sim, 2))
    assert found.first_side == first_side
    centre = sim.position_over(level.centre_mm, clearance_mm=0.0)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        where = found.planes[side].base_position_m
        assert where is not None
        lateral_mm = float((np.asarray(where) - centre) @ sim.left_direction) * 1e3
        assert lateral_mm == pytest.approx(sign * level.facet_offset_mm, abs=2.0), side
        assert found.planes[side].error_mm is not None and found.planes[side].error_mm < 3.0, side


class _StopAfter:
    """A line watcher ending the scan once the probe has travelled `mm` (as the recorded poses say)."""

    def __init__(self, mm: float) -> None:
        self.mm, self.first, self.travel, self.asked, self.frames = mm, None, 0.0, 0, 0
        self.finished = False

    def __call__(self, samples: Any, frames: Any) -> None:
        for p in samples.poses:
            pos = np.asarray(p.position_m)
            self.first = pos if self.first is None else self.first
            self.travel = max(self.travel, float(np.linalg.norm(pos - self.first)) * 1e3)
        self.frames += len(frames)

    def should_stop(self) -> bool:
        self.asked += 1
        return self.travel >= self.mm

    def finish(self) -> None:
        self.finished = True

    def describe(self) -> dict[str, Any]:
        return {"stopped_after_mm": round(self.travel, 1)}


def test_a_watcher_ends_the_scan_early_and_the_probe_stays_on_the_skin(
    tmp_path: Path, make_sim: Callable[..., Any], protocol_for: Callable[..., Any]
) -> None:
    sim: SimBackend = make_sim()
    protocol = protocol_for(sim, length_mm=90.0)
    watcher = _StopAfter(30.0)
    path = run_capture(
        sim, protocol, SafetyLimits(), tmp_path / "short.mcap", watcher=watcher, lift_off=False
    )
    session = open_session(path)
    assert session.pose is not None and session.frames is not None
    travel_mm = float(np.linalg.norm(session.pose.position_m[-1] - session.pose.position_m[0])) * 1e3
    # it decelerated from 20 mm/s at the protocol's acceleration: v² / 2a more than 30 mm, then held
    braking_mm = protocol.speed_mm_s**2 / (2 * protocol.accel_mm_s2)
    assert 30.0 + 0.5 * braking_mm < travel_mm < 30.0 + braking_mm + 1.5
    assert watcher.finished and watcher.asked > 50 and watcher.frames == len(session.frames)
    measured = session.metadata["extra"]["measured"]
    assert measured["stopped_early"] is True and measured["travelled_mm"] == pytest.approx(travel_mm, abs=0.5)
    assert session.metadata["extra"]["online"] == watcher.describe()
    assert session.labels is not None
    assert all(lv.end_mm is not None and lv.end_mm <= travel_mm for lv in session.labels.levels)
    assert abs(sim.state().contact_force_n - protocol.force_setpoint_n) < 1.5  # not lifted off

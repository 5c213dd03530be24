"""Physics of the simulator, checked on the sessions it writes (read back through spinefuse.io).

Peaks are counted with a plain band-pass along the spine and a prominence threshold, independent of the
product's own force pipeline.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import butter, find_peaks, sosfiltfilt

from spinefuse.io import Session, open_session
from spinefuse.sim.anatomy import Subject, sample_subject
from spinefuse.sim.corruptions import CorruptionRates
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.session import SimulationConfig, simulate_session

GRID_MM = 0.5


def _scan(
    tmp_path: Path,
    subject: Subject,
    *,
    setpoint: float = 10.0,
    speed: float = 20.0,
    seed: int = 0,
    rates: CorruptionRates | None = None,
    frames: bool = False,
    name: str = "s.mcap",
    frame_size: tuple[int, int] = (64, 48),
) -> Session:
    config = SimulationConfig(
        protocol=ScanProtocol(force_setpoint_n=setpoint, speed_mm_s=speed),
        corruptions=rates or CorruptionRates(),
        frames=frames,
        frame_size=frame_size,
    )
    path = tmp_path / name
    simulate_session(subject, path, config=config, seed=seed)
    return open_session(path)


def _tangential_along_spine(session: Session) -> tuple[np.ndarray, np.ndarray]:
    """Fy band-passed to 15–80 mm wavelengths, on a 0.5 mm grid along the scan (moving part only)."""
    assert session.pose is not None and session.wrench is not None
    p = session.pose.position_m
    axis = p[-1] - p[0]
    axis /= np.linalg.norm(axis)
    s_pose = (p - p[0]) @ axis * 1e3
    s = np.interp(session.wrench.t_ns, session.pose.t_ns, s_pose)
    moving = np.gradient(s) > 1e-3
    s, fy = s[moving], session.wrench.force_n[moving, 1]
    order = np.unique(s, return_index=True)[1]
    grid = np.arange(0.0, s.max(), GRID_MM)
    g = np.interp(grid, s[order], fy[order])
    sos = butter(2, [1 / 80, 1 / 15], btype="band", fs=1 / GRID_MM, output="sos")
    return grid, sosfiltfilt(sos, g)


def _lumbar(subject: Subject, grid: np.ndarray) -> np.ndarray:
    return (grid > subject.sacrum_end_mm) & (grid < subject.vertebrae[-1].end_mm + 5)


def _peak_count(subject: Subject, session: Session) -> int:
    grid, fy = _tangential_along_spine(session)
    part = -fy[_lumbar(subject, grid)]
    peaks, _ = find_peaks(part, prominence=0.3 * np.ptp(part))
    return len(peaks)


def _amplitude(subject: Subject, session: Session) -> float:
    grid, fy = _tangential_along_spine(session)
    return float(np.ptp(fy[_lumbar(subject, grid)]))


@pytest.mark.parametrize("seed", range(6))
def test_clean_scans_show_one_tangential_peak_per_level(tmp_path: Path, seed: int) -> None:
    subject = sample_subject(np.random.default_rng(seed), f"S{seed}")
    session = _scan(tmp_path, subject, setpoint=15.0 if subject.bmi > 23 else 10.0, seed=seed)
    assert _peak_count(subject, session) == len(subject.vertebrae) == 5


def test_peak_amplitude_rises_with_setpoint_and_falls_with_bmi(tmp_path: Path) -> None:
    amplitude: dict[tuple[str, float], list[float]] = {}
    for k in range(4):
        for group, bmi in (("thin", 21.0), ("heavy", 29.0)):
            subject = sample_subject(np.random.default_rng(100 + k), f"S{k}", bmi=bmi, muscularity=0.3)
            for setpoint in (2.0, 10.0, 15.0):
                session = _scan(
                    tmp_path, subject, setpoint=setpoint, seed=k, name=f"{group}{k}{setpoint}.mcap"
                )
                amplitude.setdefault((group, setpoint), []).append(_amplitude(subject, session))
    mean = {key: float(np.mean(v)) for key, v in amplitude.items()}
    for group in ("thin", "heavy"):
        assert mean[(group, 2.0)] < mean[(group, 10.0)] < mean[(group, 15.0)]
    for setpoint in (10.0, 15.0):
        assert mean[("heavy", setpoint)] < 0.8 * mean[("thin", setpoint)]


def test_force_holds_the_setpoint_through_the_scan(tmp_path: Path) -> None:
    subject = sample_subject(np.random.default_rng(3), "S3")
    session = _scan(tmp_path, subject, setpoint=15.0)
    assert session.wrench is not None
    fz = session.wrench.force_n[:, 2]
    assert np.median(fz) == pytest.approx(-15.0, abs=0.3)  # the contact pushes the probe back: -z
    assert np.percentile(np.abs(fz + 15.0), 95) < 2.0


def test_labels_agree_with_the_anatomy_and_the_trajectory(tmp_path: Path) -> None:
    subject = sample_subject(np.random.default_rng(4), "S4")
    session = _scan(tmp_path, subject, speed=20.0)
    assert session.labels is not None and session.pose is not None
    assert [s.level for s in session.labels.levels] == ["L5", "L4", "L3", "L2", "L1"]
    p = session.pose.position_m
    s_pose = np.linalg.norm(p - p[0], axis=1) * 1e3
    for seg, v in zip(session.labels.levels, subject.vertebrae, strict=True):
        assert seg.start_mm == pytest.approx(v.start_mm, abs=1e-3)
        assert seg.end_mm == pytest.approx(v.end_mm, abs=1e-3)
        assert seg.start_ns is not None and seg.end_ns is not None
        at_start = np.interp(seg.start_ns, session.pose.t_ns, s_pose)
        at_end = np.interp(seg.end_ns, session.pose.t_ns, s_pose)
        assert at_start == pytest.approx(v.start_mm, abs=1.0)  # pose noise and lateral wander, < 1 mm
        assert at_end == pytest.approx(v.end_mm, abs=1.0)
    assert session.metadata["simulated"] is True


def test_streams_have_the_documented_rates(tmp_path: Path) -> None:
    session = _scan(tmp_path, sample_subject(np.random.default_rng(5), "S5"), frames=True)
    rates = {s.role: s.rate_hz for s in session.streams}
    assert rates["wrench"] == pytest.approx(500.0, rel=0.02)
    assert rates["pose"] == pytest.approx(100.0, rel=0.02)
    assert rates["frames"] == pytest.approx(30.0, rel=0.02)
    assert all(not s.gaps for s in session.streams)


def test_same_seed_gives_identical_bytes(tmp_path: Path) -> None:
    subject = sample_subject(np.random.default_rng(6), "S6")
    config = SimulationConfig(corruptions=CorruptionRates.preset("paper"), frame_size=(64, 48))
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    simulate_session(subject, a, config=config, seed=11)
    simulate_session(subject, b, config=config, seed=11)
    simulate_session(subject, c, config=config, seed=12)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_subject_motion_adds_force_transients(tmp_path: Path) -> None:
    subject = sample_subject(np.random.default_rng(7), "S7")
    clean = _scan(tmp_path, subject, name="clean.mcap", seed=1)
    moved = _scan(tmp_path, subject, name="moved.mcap", seed=1, rates=CorruptionRates(subject_motion=1.0))
    assert moved.metadata["extra"]["corruptions"]["motion"]["events"] >= 1
    assert clean.wrench is not None and moved.wrench is not None
    spread = [
        float(np.percentile(np.abs(np.diff(w.force_n[:, 2])), 99.9)) for w in (clean.wrench, moved.wrench)
    ]
    assert (
        np.ptp(moved.wrench.force_n[:, 2]) > 1.5 * np.ptp(clean.wrench.force_n[:, 2]) or spread[1] > spread[0]
    )


def test_muscular_subjects_have_weaker_force_peaks(tmp_path: Path) -> None:
    subject = sample_subject(np.random.default_rng(8), "S8", muscularity=0.1)
    clean = _scan(tmp_path, subject, setpoint=15.0, name="clean.mcap", seed=2)
    strong = _scan(
        tmp_path, subject, setpoint=15.0, name="strong.mcap", seed=2, rates=CorruptionRates(muscular=1.0)
    )
    assert _amplitude(subject, strong) < 0.75 * _amplitude(subject, clean)


def test_frame_drops_show_as_gaps(tmp_path: Path) -> None:
    subject = sample_subject(np.random.default_rng(9), "S9")
    session = _scan(tmp_path, subject, frames=True, rates=CorruptionRates(frame_drops=0.03), seed=3)
    dropped = session.metadata["extra"]["corruptions"]["dropped_frames"]
    stream = session.stream("frames")
    assert stream is not None and session.frames is not None
    assert dropped > 0
    assert len(session.frames) == stream.count
    assert stream.gaps, "dropped frames must appear as gaps"
    missing = sum(round(g.duration_ns / 1e9 * 30.0) - 1 for g in stream.gaps)
    assert missing == dropped


def test_clock_skew_shifts_the_frame_clock(tmp_path: Path) -> None:
    subject = sample_subject(np.random.default_rng(10), "S10")
    from spinefuse.io import OpenOptions

    path = tmp_path / "skew.mcap"
    config = SimulationConfig(corruptions=CorruptionRates(clock_skew=1.0), frame_size=(32, 24))
    simulate_session(subject, path, config=config, seed=4)
    header = open_session(path, OpenOptions(time_base="header"))
    log = open_session(path)
    assert header.frames is not None and log.frames is not None
    extra = header.metadata["extra"]["corruptions"]
    offset = (header.frames.t_ns - log.frames.t_ns) / 1e6  # ms
    skew = extra["frame_clock_skew_ppm"] * 1e-6 * (log.frames.t_ns - log.frames.t_ns[0]) / 1e6
    expected = extra["frame_clock_offset_ms"] + skew - 1.3  # minus the mean transport latency
    assert np.median(np.abs(offset - expected)) < 0.5
    assert abs(extra["frame_clock_offset_ms"]) > 0.0


def test_poor_visibility_lowers_bone_contrast_in_frames(tmp_path: Path) -> None:
    subject = sample_subject(np.random.default_rng(11), "S11", bmi=21.0)
    contrast = []
    for name, rates in (("clear", CorruptionRates()), ("poor", CorruptionRates(poor_visibility=1.0))):
        session = _scan(
            tmp_path, subject, frames=True, rates=rates, name=f"{name}.mcap", frame_size=(128, 96)
        )
        assert session.frames is not None
        images = np.stack([f.image.astype(float) for f in session.frames])
        contrast.append(float(images.std(axis=0).mean()))  # how much the picture changes along the spine
    assert contrast[1] < 0.8 * contrast[0]


def test_replace_keeps_subject_frozen() -> None:
    subject = sample_subject(np.random.default_rng(12), "S12")
    assert replace(subject, bmi=30.0).bmi == 30.0 and subject.bmi != 30.0

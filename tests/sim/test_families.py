"""Randomisation families: labels stay exact truth, the sensor conventions, partial scans, reproducibility."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse.io import Session, open_session
from spinefuse.io.validate import validate_recording
from spinefuse.sim import list_families, simulate_family_cohort
from spinefuse.sim.anatomy import Subject, sample_subject
from spinefuse.sim.cohort import FAMILY_FILE, CohortSpec, simulate_cohort
from spinefuse.sim.display import DisplayConfig, FrameGrabber
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.families import FAMILIES, get_family
from spinefuse.sim.family_ranges import Family
from spinefuse.sim.randomise import draw_session_config, session_rng
from spinefuse.sim.session import SimulationConfig, simulate_session


def _session(
    tmp_path: Path,
    family: str | Family,
    seed: int,
    *,
    frames: bool = False,
    frame_size: tuple[int, int] = (48, 40),
    name: str | None = None,
) -> tuple[Subject, SimulationConfig, Session]:
    fam = get_family(family)
    subject = sample_subject(np.random.default_rng(seed), f"S{seed}", ranges=fam.anatomy)
    base = SimulationConfig(frames=frames, frame_size=frame_size)
    config = draw_session_config(fam, subject, base, session_rng(seed))
    path = tmp_path / (name or f"{fam.name}-{seed}.mcap")
    simulate_session(subject, path, config=config, seed=seed)
    return subject, config, open_session(path)


def _position_along(session: Session, t_ns: int) -> float:
    """Where the probe was at `t_ns` along the scan [mm], from the recorded pose (projection on the
    first-to-farthest direction, from the first pose sample)."""
    assert session.pose is not None
    p = session.pose.position_m
    far = p[int(np.argmax(np.linalg.norm(p - p[0], axis=1)))]
    axis = (far - p[0]) / np.linalg.norm(far - p[0])
    s = (p - p[0]) @ axis * 1e3
    return float(np.interp(t_ns, session.pose.t_ns, s))


def test_the_families_are_listed_and_unknown_names_are_refused() -> None:
    names = list_families()
    assert names[0] == "paper" and len(names) == len(set(names)) >= 6
    for name in (
        "invivo",
        "phantom",
        "lowcontrast",
        "foreign-sensor",
        "fast-scan",
        "grabber",
        "partial-scan",
    ):
        assert name in names
    with pytest.raises(ValueError, match="unknown randomisation family 'nope'"):
        get_family("nope")


@pytest.mark.parametrize("family", list(FAMILIES))
def test_labels_are_the_anatomy_under_every_family(tmp_path: Path, family: str) -> None:
    for seed in (1, 2):
        subject, config, session = _session(tmp_path, family, seed)
        assert session.labels is not None
        s0 = config.protocol.start_mm
        end = s0 + (config.protocol.length_mm or subject.span_mm - s0)
        expected = [v for v in subject.vertebrae if v.start_mm >= s0 and v.end_mm <= end]
        assert [seg.level for seg in session.labels.levels] == [v.level for v in expected]
        for seg, v in zip(session.labels.levels, expected, strict=True):
            assert seg.start_mm == pytest.approx(v.start_mm - s0, abs=1e-3)
            assert seg.end_mm == pytest.approx(v.end_mm - s0, abs=1e-3)
            # the probe was over the level's edges when the labels say it was (pose noise ~0.03 mm, and the
            # 10 ms pose period at up to 40 mm/s)
            assert seg.start_ns is not None and seg.end_ns is not None
            assert _position_along(session, seg.start_ns) == pytest.approx(seg.start_mm, abs=0.6)
            assert _position_along(session, seg.end_ns) == pytest.approx(seg.end_mm, abs=0.6)
        if family != "paper":
            drawn = session.metadata["extra"]["randomisation"]
            assert drawn["family"] == family


def _cruise_friction_n(session: Session) -> float:
    """Mean force along the travel axis of the sensor (y) while the probe cruises [N]."""
    assert session.pose is not None and session.wrench is not None
    p = session.pose.position_m
    s = np.linalg.norm(p - p[0], axis=1) * 1e3
    t = (session.pose.t_ns - session.pose.t_ns[0]) * 1e-9
    v = np.gradient(s, t)
    cruise = v > 0.8 * np.percentile(v, 95)
    tw = (session.wrench.t_ns - session.pose.t_ns[0]) * 1e-9
    in_cruise = np.interp(tw, t, cruise.astype(float)) > 0.99
    return float(session.wrench.force_n[in_cruise, 1].mean())


def test_foreign_sensor_reports_the_opposite_sign_along_travel(tmp_path: Path) -> None:
    for seed in (3, 4):
        _, native_cfg, native = _session(tmp_path, "invivo", seed)
        _, foreign_cfg, foreign = _session(tmp_path, "foreign-sensor", seed)
        assert native_cfg.sensors.reports == "on_probe" and foreign_cfg.sensors.reports == "on_tissue"
        assert 10.0 <= abs(foreign_cfg.sensor_yaw_deg) <= 60.0
        # friction opposes the motion: on the probe it points back (−y), on the tissue forward (+y)
        assert _cruise_friction_n(native) < -0.1
        assert _cruise_friction_n(foreign) > 0.1
        assert native.wrench is not None and foreign.wrench is not None
        assert np.median(native.wrench.force_n[:, 2]) < -1.0 < 1.0 < np.median(foreign.wrench.force_n[:, 2])


@pytest.mark.parametrize("family", ["invivo", "phantom"])
def test_spacing_lies_in_the_stated_range(family: str) -> None:
    ranges = get_family(family).anatomy
    assert ranges.spacing_limits_mm is not None
    lo, hi = ranges.spacing_limits_mm
    rng = np.random.default_rng(0)
    spacings = []
    for k in range(200):
        subject = sample_subject(rng, f"S{k}", ranges=ranges)
        spacings.extend(np.diff([v.centre_mm for v in subject.vertebrae]))
    assert lo - 1e-3 <= min(spacings) and max(spacings) <= hi + 1e-3
    assert max(spacings) - min(spacings) > 0.6 * (hi - lo)  # the range is used, not a corner of it
    if family == "phantom":
        assert (lo, hi) == (25.0, 45.0)


def test_partial_scans_lack_the_levels_they_did_not_scan(tmp_path: Path) -> None:
    fam = get_family("partial-scan")
    seen = {"start": False, "stop": False}
    for seed in range(8):
        subject, config, session = _session(tmp_path, fam, seed)
        drawn = config.randomisation
        assert drawn is not None and session.labels is not None
        levels = [seg.level for seg in session.labels.levels]
        s0 = config.protocol.start_mm
        s1 = s0 + (config.protocol.length_mm or 0.0)
        for note in drawn["scan"]["partial"]:
            if note.startswith("starts above the sacrum"):
                seen["start"] = True
                assert s0 > subject.sacrum_end_mm
                missing = ["L5"] if "L5" in note else []
                assert all(m not in levels for m in missing)
                assert levels[0] == ("L4" if missing else "L5")
            if note.startswith("stops before L1"):
                seen["stop"] = True
                assert s1 < subject.vertebrae[-1].start_mm
                assert "L1" not in levels and levels[-1] == ("L3" if "L2" in note else "L2")
        # and never a level the probe passed over only in part
        for v in subject.vertebrae:
            if v.level in levels:
                assert s0 <= v.start_mm and v.end_mm <= s1
            else:
                assert v.start_mm < s0 or v.end_mm > s1
    assert seen["start"] and seen["stop"]


def test_reversals_and_pauses_keep_first_crossings(tmp_path: Path) -> None:
    fam = replace(
        get_family("partial-scan"),
        scan=replace(
            get_family("partial-scan").scan,
            reversals_per_scan=4.0,
            pauses_per_scan=2.0,
            partial_start_probability=0.0,
            partial_stop_probability=0.0,
        ),
    )

    # the first seed whose draw has both (Poisson counts: a given seed may draw no pause)
    def drawn(k: int) -> ScanProtocol:
        subject = sample_subject(np.random.default_rng(k), f"S{k}", ranges=fam.anatomy)
        return draw_session_config(fam, subject, SimulationConfig(), session_rng(k)).protocol

    seed = next(k for k in range(6, 60) if drawn(k).reversals and drawn(k).pauses)
    _, config, session = _session(tmp_path, fam, seed)
    assert config.protocol.reversals and config.protocol.pauses
    assert session.pose is not None and session.labels is not None
    p = session.pose.position_m
    axis = (p[-1] - p[0]) / np.linalg.norm(p[-1] - p[0])
    s = (p - p[0]) @ axis * 1e3
    assert np.diff(s).min() < -0.05  # it does go back
    assert [seg.level for seg in session.labels.levels] == ["L5", "L4", "L3", "L2", "L1"]
    for seg in session.labels.levels:
        assert seg.start_ns is not None
        before = s[session.pose.t_ns < seg.start_ns - 20_000_000]
        assert before.size == 0 or before.max() < seg.start_mm + 0.3  # the first time it got there


def test_randomisation_is_reproducible_by_seed(tmp_path: Path) -> None:
    spec = CohortSpec(datasets=(2,), subjects={2: 1}, setpoints_n=(10.0,), speeds_mm_s=(20.0, 40.0))
    a = simulate_family_cohort("invivo", tmp_path / "a", seed=3, spec=spec, frame_size=(32, 24))
    b = simulate_family_cohort("invivo", tmp_path / "b", seed=3, spec=spec, frame_size=(32, 24))
    manifest = json.loads(a.read_text())
    assert manifest == json.loads(b.read_text()) and "invivo" in manifest["name"]
    assert json.loads((a.parent / FAMILY_FILE).read_text())["name"] == "invivo"
    drawn = []
    for entry in manifest["sessions"]:
        pa, pb = a.parent / entry["path"], b.parent / entry["path"]
        assert pa.read_bytes() == pb.read_bytes()
        report = validate_recording(pa)
        assert report.ok, report.problems
        drawn.append(open_session(pa).metadata["extra"]["randomisation"])
    assert drawn[0] != drawn[1]  # each session draws its own
    # another seed, other draws (the draw alone: no need to simulate the sessions)
    fam = get_family("invivo")
    subject = sample_subject(np.random.default_rng(0), "S", ranges=fam.anatomy)
    one = draw_session_config(fam, subject, SimulationConfig(), session_rng(1))
    again = draw_session_config(fam, subject, SimulationConfig(), session_rng(1))
    other = draw_session_config(fam, subject, SimulationConfig(), session_rng(2))
    assert one == again and one.randomisation != other.randomisation


def test_paper_family_is_the_unrandomised_simulator(tmp_path: Path) -> None:
    spec = CohortSpec(datasets=(1,), subjects={1: 1})
    plain = simulate_cohort(tmp_path / "plain", spec=spec, seed=1, frame_size=(32, 24))
    paper = simulate_family_cohort("paper", tmp_path / "paper", seed=1, spec=spec, frame_size=(32, 24))
    for entry in json.loads(plain.read_text())["sessions"]:
        assert (plain.parent / entry["path"]).read_bytes() == (paper.parent / entry["path"]).read_bytes()


def test_jpeg_frames_differ_from_raw_but_stay_close(tmp_path: Path) -> None:
    fam = get_family("grabber")
    subject = sample_subject(np.random.default_rng(7), "S7", ranges=fam.anatomy)
    base = SimulationConfig(
        frame_size=(96, 72), protocol=replace(SimulationConfig().protocol, length_mm=30.0)
    )
    config = draw_session_config(fam, subject, base, session_rng(7))
    assert config.display is not None and config.display.jpeg_quality is not None
    raw = replace(config, display=replace(config.display, jpeg_quality=None))
    frames = []
    for name, cfg in (("jpeg", config), ("raw", raw)):
        simulate_session(subject, tmp_path / f"{name}.mcap", config=cfg, seed=7)
        session = open_session(tmp_path / f"{name}.mcap")
        assert session.frames is not None
        frames.append(np.stack([f.image.astype(np.float64) for f in session.frames]))
    jpeg, plain = frames
    assert jpeg.shape == plain.shape == (jpeg.shape[0], 72, 96)
    diff = np.abs(jpeg - plain)
    assert diff.mean() > 0.5  # compression changes the pixels …
    assert diff.mean() < 0.25 * plain.std()  # … but not the picture


def test_grabber_letterbox_overlay_and_resolution() -> None:
    display = DisplayConfig(image_box=(0.2, 0.0, 1.0, 1.0), resolution_scale=0.5, overlay=True)
    grabber = FrameGrabber(display, (200, 160), seed=1)
    assert grabber.render_size == (80, 80)
    image = np.full((80, 80), 100, np.uint8)
    frame = grabber.grab(image)
    assert frame.shape == (160, 200)
    panel = frame[:, :40]
    assert panel.max() == display.overlay_gray and np.mean(panel == 0) > 0.7  # black panel, white glyphs
    assert np.median(frame[:, 40:]) == 100
    with pytest.raises(ValueError, match="image_box"):
        DisplayConfig(image_box=(0.5, 0.0, 0.4, 1.0))


def test_phantom_frames_look_unlike_invivo_frames(tmp_path: Path) -> None:
    """Phantom gel has no fat/muscle layering: its rows above the bone vary less in mean brightness."""
    spreads = {}
    for family in ("invivo", "phantom"):
        fam = replace(get_family(family), image=replace(get_family(family).image, letterbox_probability=0.0))
        row_spread = []
        for seed in (1, 2, 3):
            subject = sample_subject(np.random.default_rng(seed), "S", ranges=fam.anatomy)
            base = SimulationConfig(
                frame_size=(64, 64), protocol=replace(SimulationConfig().protocol, length_mm=8.0)
            )
            config = draw_session_config(fam, subject, base, session_rng(seed))
            config = replace(config, display=None)
            simulate_session(subject, tmp_path / f"{family}{seed}.mcap", config=config, seed=seed)
            session = open_session(tmp_path / f"{family}{seed}.mcap")
            assert session.frames is not None
            img = np.mean([f.image.astype(float) for f in session.frames], axis=0)
            assert config.bmode is not None
            rows = int(64 * min(subject.sacrum_depth_mm - 3.0, config.bmode.depth_mm) / config.bmode.depth_mm)
            profile = img[3:rows].mean(axis=1)
            row_spread.append(float(np.std(np.diff(profile))))
        spreads[family] = float(np.mean(row_spread))
    assert spreads["phantom"] < spreads["invivo"], spreads


def test_a_family_randomises_the_sensing_of_lateral_sweeps(tmp_path: Path) -> None:
    from spinefuse.sim.sweep import SWEEP_PROTOCOL, simulate_sweep

    fam = get_family("foreign-sensor")
    subject = sample_subject(np.random.default_rng(2), "S2", ranges=fam.anatomy)
    base = SimulationConfig(protocol=SWEEP_PROTOCOL, frame_size=(32, 24))
    config = draw_session_config(fam, subject, base, session_rng(2), transverse=False)
    assert config.protocol == SWEEP_PROTOCOL and config.bmode is None  # geometry and images untouched
    result = simulate_sweep(subject, "L3", tmp_path / "sweep.mcap", config=config, seed=2)
    session = open_session(result.path)
    assert session.wrench is not None and session.labels is not None
    assert np.median(session.wrench.force_n[:, 2]) > 1.0  # the probe's force on the tissue: +z
    assert session.metadata["extra"]["randomisation"]["contact"]["reports"] == "on_tissue"
    assert len(session.labels.facets) == 2


def test_families_never_share_subjects_for_the_same_seed() -> None:
    from spinefuse.sim.cohort import plan_cohort

    spec = CohortSpec(datasets=(1,), subjects={1: 4})
    people = {}
    for name in ("invivo", "foreign-sensor", "fast-scan"):
        fam = get_family(name)
        plans = plan_cohort(spec, 0, fam.anatomy, fam.seed_salt)
        people[name] = {(p.subject.bmi, p.subject.vertebrae[0].centre_mm) for p in plans}
        assert len({p.seed for p in plans}) == len(plans)
    assert not people["invivo"] & people["foreign-sensor"]
    assert not people["invivo"] & people["fast-scan"]
    assert get_family("paper").seed_salt is None

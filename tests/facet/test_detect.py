"""Facet planes named by the side the sweep crosses first: simulated sweeps both ways, the metadata's
`sweep_first_side`, and recordings that do not have it."""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.facet import detect_facets, first_side_of, frame_positions, locate_facets
from spinefuse.io import Session, open_session
from spinefuse.models.frame_model import FrameModel
from spinefuse.models.frames import Preprocessing
from spinefuse.models.scoring import FrameScores
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.sim.anatomy import Subject, sample_subject
from spinefuse.sim.session import SimulationConfig, heading_rotation
from spinefuse.sim.sweep import SWEEP_PROTOCOL, simulate_sweep

HALF_WIDTH_MM = 30.0


@pytest.fixture(scope="module")
def subject() -> Subject:
    return sample_subject(np.random.default_rng(7), "S07", bmi=24.0)


@pytest.fixture(scope="module")
def config() -> SimulationConfig:
    return SimulationConfig(protocol=replace(SWEEP_PROTOCOL, speed_mm_s=20.0), frame_size=(32, 24))


@pytest.fixture(scope="module", params=["right", "left"])
def sweep(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    subject: Subject,
    config: SimulationConfig,
) -> Session:
    out = tmp_path_factory.mktemp("sweep") / f"sweep-{request.param}.mcap"
    simulate_sweep(
        subject, "L3", out, config=config, seed=7, half_width_mm=HALF_WIDTH_MM, first_side=request.param
    )
    return open_session(out)


def _across_mm(
    session: Session, subject: Subject, config: SimulationConfig, base_m: np.ndarray
) -> np.ndarray:
    """Offset [mm] to the subject's left of the L3 midline of base positions (the simulated geometry)."""
    spine = heading_rotation(config.heading_deg)[:, 1]
    left = np.array([-spine[1], spine[0], 0.0])
    centre_mm = next(v.centre_mm for v in subject.vertebrae if v.level == "L3")
    centre = np.asarray(config.start_position_m) + spine * centre_mm * 1e-3
    return np.asarray((base_m - centre) @ left * 1e3)


def _oracle(session: Session, subject: Subject, config: SimulationConfig) -> FrameScores:
    """Facet probability from the simulated anatomy, blind to the sides: a 2 mm bump at either facet."""
    assert session.frames is not None
    t = session.frames.t_ns
    _, base = frame_positions(session, t)
    x = _across_mm(session, subject, config, base)
    offset = next(v.facet_offset_mm for v in subject.vertebrae if v.level == "L3")
    p = np.maximum(np.exp(-0.5 * ((x - offset) / 2.0) ** 2), np.exp(-0.5 * ((x + offset) / 2.0) ** 2))
    return FrameScores(t, np.where(np.isfinite(p), p, 0.0), t, 1, {}, {})


def test_a_simulated_sweep_names_each_plane_by_its_side(
    sweep: Session, subject: Subject, config: SimulationConfig
) -> None:
    first = sweep.metadata["sweep_first_side"]
    assert sweep.metadata["scan_direction"].startswith(f"{first} to ")
    found = locate_facets(sweep, _oracle(sweep, subject, config))
    assert found.first_side == first
    offset = next(v.facet_offset_mm for v in subject.vertebrae if v.level == "L3")
    for side, sign in (("left", 1.0), ("right", -1.0)):
        plane = found.planes[side]
        assert plane.base_position_m is not None
        across = float(_across_mm(sweep, subject, config, np.asarray(plane.base_position_m)))
        assert across == pytest.approx(sign * offset, abs=2.0), side  # on the subject's own side
        assert plane.error_mm is not None and plane.error_mm < 3.0, side  # and at its label
    first_plane = found.planes[first]
    assert first_plane.position_mm < found.planes["left" if first == "right" else "right"].position_mm


def test_a_recording_without_the_field_reads_the_scan_direction(
    sweep: Session, subject: Subject, config: SimulationConfig
) -> None:
    metadata = {k: v for k, v in sweep.metadata.items() if k != "sweep_first_side"}
    old = replace(sweep, metadata=metadata)
    found = locate_facets(old, _oracle(old, subject, config))
    assert found.first_side == sweep.metadata["sweep_first_side"]  # 'left to right …' → left, else right
    # a recording that says neither: right first, as before
    vague = replace(sweep, metadata={**metadata, "scan_direction": "lateral (paramedian-sagittal sweep)"})
    assert locate_facets(vague, _oracle(vague, subject, config)).first_side == "right"


def test_detect_facets_takes_the_first_side_from_the_metadata(sweep: Session) -> None:
    import torch

    torch.manual_seed(0)
    module = torch.nn.Sequential(
        torch.nn.AdaptiveAvgPool2d(1), torch.nn.Flatten(), torch.nn.Linear(3, 2)
    ).eval()
    model = FrameModel(module, Preprocessing(input_size=(16, 16)), "tiny", ("non-facet", "facet"), {}, "0")
    found = detect_facets(sweep, model, scoring=ScoringConfig(stride=4, backend="torch", threads=1))
    assert found.first_side == sweep.metadata["sweep_first_side"]
    a, b = (
        found.planes[s].position_mm
        for s in (found.first_side, "left" if found.first_side == "right" else "right")
    )
    assert a < b


def test_the_side_rule() -> None:
    assert first_side_of({"sweep_first_side": "left", "scan_direction": "lateral"}) == "left"
    assert first_side_of({"sweep_first_side": "right"}) == "right"
    assert first_side_of({"scan_direction": "left to right (lateral)"}) == "left"
    assert first_side_of({"scan_direction": "lateral (paramedian-sagittal sweep)"}) == "right"
    assert first_side_of({}) == "right"
    assert first_side_of("Left to right") == "left"  # a scan_direction alone, as before
    with pytest.raises(ConfigError, match="sweep_first_side must be 'right' or 'left', not 'up'"):
        first_side_of({"sweep_first_side": "up"})


def test_the_field_wins_over_a_contradicting_scan_direction(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="spinefuse"):
        assert first_side_of({"sweep_first_side": "left", "scan_direction": "right to left"}) == "left"
    assert "sweep_first_side 'left' but scan_direction 'right to left'" in caplog.text


def test_a_bad_first_side_names_the_recording(
    sweep: Session, subject: Subject, config: SimulationConfig
) -> None:
    bad = replace(sweep, metadata={**sweep.metadata, "sweep_first_side": "cranial"})
    with pytest.raises(ConfigError, match=rf"{Path(sweep.source).name}: sweep_first_side must be"):
        locate_facets(bad, _oracle(bad, subject, config))


def test_an_unknown_first_side_is_refused_before_anything_is_read(tmp_path: Path) -> None:
    missing = tmp_path / "none.mcap"
    with pytest.raises(ConfigError, match=r"^unknown first side 'up' \(one of right, left\)$"):
        detect_facets(missing, tmp_path / "none.safetensors", first_side="up")

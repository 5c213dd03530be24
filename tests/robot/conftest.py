"""Small, fast simulated captures: 64×48 frames, a short approach, short scans."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from spinefuse.robot import CaptureProtocol, SimBackend, SimBackendConfig

SimFactory = Callable[..., SimBackend]
ProtocolFactory = Callable[..., CaptureProtocol]


@pytest.fixture
def make_sim() -> SimFactory:
    """A simulated robot over a BMI-24 subject, the probe 15 mm above the skin at the sacrum."""

    def make(*, seed: int = 3, bmi: float = 24.0, **config: Any) -> SimBackend:
        cfg = SimBackendConfig(frame_size=(64, 48), home_clearance_mm=15.0, **config)
        return SimBackend.for_bmi(bmi, seed=seed, config=cfg)

    return make


@pytest.fixture
def protocol_for() -> ProtocolFactory:
    """The paper's protocol for the backend's subject, starting 10 mm above the sacrum, shortened."""

    def make(sim: SimBackend, *, length_mm: float = 60.0, **overrides: Any) -> CaptureProtocol:
        start = sim.position_over(0.0, clearance_mm=10.0)
        direction = sim.spine_direction
        overrides.setdefault("approach_speed_mm_s", 20.0)
        return CaptureProtocol.for_bmi(
            sim.subject.bmi,
            (float(start[0]), float(start[1]), float(start[2])),
            scan_direction=(float(direction[0]), float(direction[1]), float(direction[2])),
            length_mm=length_mm,
            **overrides,
        )

    return make

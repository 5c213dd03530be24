"""One simulated session as `spinefuse simulate session` asks for it: the subject's choices checked, the
rest drawn, the set point from the paper's rule (`protocol.optimal_setpoint_n`) unless given."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..config import Config
from ..errors import ConfigError
from ..progress import CountProgress
from ..protocol import OPTIMAL_SPEED_MM_S, optimal_setpoint_n
from .anatomy import check_bmi, sample_subject
from .corruptions import CorruptionRates
from .dynamics import ScanProtocol
from .families import get_family
from .family_ranges import Family
from .randomise import draw_session_config, session_rng
from .session import SimulatedSession, SimulationConfig, simulate_session

SEXES: tuple[str, ...] = ("female", "male")


@dataclass(frozen=True)
class SessionRequest(Config):
    """What one simulated session is asked for; None: drawn (subject) or the paper's rule (set point)."""

    bmi: float | None = None
    """Body-mass index [kg/m²], within `anatomy.BMI_RANGE_KG_M2`."""
    sex: str | None = None
    muscularity: float | None = None
    """0 (slight) … 1 (very muscular)."""
    setpoint_n: float | None = None
    """Force set point [N]; None: 10 N below BMI 23, 15 N from 23."""
    speed_mm_s: float = OPTIMAL_SPEED_MM_S
    frame_size: tuple[int, int] = (800, 600)
    """Frame width and height [px]."""
    corruptions: str = "none"
    """A `CorruptionRates` preset."""
    seed: int = 0
    subject_id: str = "SIM-01"
    family: str | None = None
    """Randomisation family (`sim.families`); None: 'paper', the unrandomised simulator."""

    def __post_init__(self) -> None:
        if self.sex not in (None, *SEXES):
            raise ConfigError(f"sex must be 'female' or 'male', not {self.sex!r}")
        if not self.speed_mm_s > 0 or (self.setpoint_n is not None and not self.setpoint_n > 0):
            raise ConfigError("--speed and --setpoint must be positive (mm/s, N)")
        if self.bmi is not None:
            check_bmi(self.bmi, "--bmi")
        if self.muscularity is not None and not 0.0 <= self.muscularity <= 1.0:
            raise ConfigError(f"--muscularity must lie in [0, 1], not {self.muscularity:g}")


class RequestedSession(NamedTuple):
    """The session written, the family it was drawn from and the set point it ran at [N]."""

    session: SimulatedSession
    family: Family
    force_setpoint_n: float


def simulate_requested_session(
    out_path: str | Path, request: SessionRequest, *, progress: CountProgress | None = None
) -> RequestedSession:
    """Draw the subject of `request`, simulate its scan and write it to `out_path` (MCAP)."""
    family = get_family(request.family or "paper")
    subject = sample_subject(
        np.random.default_rng(request.seed),
        request.subject_id,
        bmi=request.bmi,
        sex=request.sex,
        muscularity=request.muscularity,
        ranges=family.anatomy,
    )
    force = request.setpoint_n if request.setpoint_n is not None else optimal_setpoint_n(subject.bmi)
    config = SimulationConfig(
        protocol=ScanProtocol(force_setpoint_n=force, speed_mm_s=request.speed_mm_s),
        corruptions=CorruptionRates.preset(request.corruptions),
        frame_size=request.frame_size,
    )
    config = draw_session_config(family, subject, config, session_rng(request.seed))
    result = simulate_session(subject, out_path, config=config, seed=request.seed, progress=progress)
    return RequestedSession(result, family, force)

"""The paper's acquisition protocol, in one place: the scan and sweep parameters that the simulator
(`spinefuse.sim`) and the capture driver (`spinefuse.robot`) share, and the set point chosen from BMI.

Transverse scan along the spine: 20 mm/s (the paper's optimal speed), set point by the BMI rule (10 N below
BMI 23, 15 N from 23), accelerating at 80 mm/s², settling 1 s in contact before moving and holding 0.5 s at
the end. Paramedian-sagittal facet sweep (Dataset 3): the probe turned 90° about its axis, 5 mm/s under a
light 2 N, accelerating at 20 mm/s², ±35 mm across the back, from the subject's right to the left (both
record it as `sweep_first_side` in the session metadata; `spinefuse.facet` names the planes by it).
"""

from __future__ import annotations

from .errors import ConfigError
from .paper import SETPOINT_RULE, table_i

BMI_THRESHOLD = SETPOINT_RULE.bmi_threshold
"""BMI [kg/m²] from which the higher set point is used (`paper.SETPOINT_RULE`)."""
LOW_SETPOINT_N = SETPOINT_RULE.low_n
HIGH_SETPOINT_N = SETPOINT_RULE.high_n
OPTIMAL_SPEED_MM_S = SETPOINT_RULE.optimal_speed_mm_s
"""The paper's optimal scan speed [mm/s] (its test sessions)."""

SCAN_ACCEL_MM_S2 = 80.0
"""Acceleration and deceleration of the transverse scan [mm/s²]."""
SCAN_SETTLE_S = 1.0
"""Time in contact at the set point before the scan moves [s]."""
SCAN_HOLD_END_S = 0.5
"""Time in contact after the scan stops [s]."""

SWEEP_SPEED_MM_S = table_i(3).speeds_mm_s[0]
"""Speed of the paramedian-sagittal facet sweep [mm/s] (Table I, Dataset 3)."""
SWEEP_SETPOINT_N = table_i(3).setpoints_n[0]
"""Contact-force set point of the facet sweep [N] (Table I, Dataset 3)."""
SWEEP_ACCEL_MM_S2 = 20.0
"""Acceleration and deceleration of the facet sweep [mm/s²]."""
SWEEP_HALF_WIDTH_MM = 35.0
"""The facet sweep runs this far either side of the midline [mm]."""
SIDES: tuple[str, str] = ("right", "left")
"""The subject's sides (data_schema: a facet plane's `side`), in the order the facet sweep crosses them."""
SWEEP_FIRST_SIDE = SIDES[0]
"""The side of the subject the facet sweep starts on and crosses first: 'right' (it ends on the left)."""
PARAMEDIAN_ROTATION_DEG = 90.0
"""How far the probe turns about its own axis between the transverse scan and the facet sweep [deg]."""


def other_side(side: str) -> str:
    """The subject's other side: 'left' for 'right' and back; anything else raises `ConfigError`."""
    if side not in SIDES:
        raise ConfigError(f"side must be 'left' or 'right', not {side!r}")
    return SIDES[1 - SIDES.index(side)]


def optimal_setpoint_n(bmi: float) -> float:
    """Contact-force set point [N] for a subject: 10 N below BMI 23, 15 N from 23 (the paper's rule)."""
    return LOW_SETPOINT_N if bmi < BMI_THRESHOLD else HIGH_SETPOINT_N


def is_optimal(bmi: float | None, force_setpoint_n: float | None, speed_mm_s: float | None) -> bool:
    """Whether a session ran at the paper's optimal parameters for its subject (unknowns: no)."""
    if bmi is None or force_setpoint_n is None or speed_mm_s is None:
        return False
    return (
        abs(force_setpoint_n - optimal_setpoint_n(bmi)) < 1e-6 and abs(speed_mm_s - OPTIMAL_SPEED_MM_S) < 1e-6
    )

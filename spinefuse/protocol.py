"""The paper's acquisition protocol, in one place: the set point chosen from BMI and the scan speed."""

from __future__ import annotations

BMI_THRESHOLD = 23.0
"""BMI [kg/m²] from which the higher set point is used."""
LOW_SETPOINT_N = 10.0
HIGH_SETPOINT_N = 15.0
OPTIMAL_SPEED_MM_S = 20.0
"""The paper's optimal scan speed [mm/s] (its test sessions)."""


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

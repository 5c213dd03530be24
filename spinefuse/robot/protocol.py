"""The capture protocol: where the scan starts, where it goes, how fast and how hard (the paper's values).

Frames: positions in metres in the robot base frame; the probe points down (its z axis along base −z, into
the patient) and the contact force is controlled along that axis, so the scan direction must be (nearly)
horizontal. Defaults are the protocol the simulator uses too (`spinefuse.protocol`): 20 mm/s, the BMI
set-point rule (10 N below BMI 23, 15 N from 23), the acceleration, settle and hold times, and the
paramedian sweep (90° about the probe axis, 5 mm/s, 2 N, ±35 mm across the back, from the subject's right
to the left).

The subject lies prone (back up, base +z) and `scan_direction` points cranially along the spine, so the
subject's left is up × cranial (`CaptureProtocol.left_direction`); the facet sweep's sides are taken from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np

from ..arrays import FloatArray
from ..config import Config
from ..errors import ConfigError
from ..protocol import (
    LOW_SETPOINT_N,
    OPTIMAL_SPEED_MM_S,
    PARAMEDIAN_ROTATION_DEG,
    SCAN_ACCEL_MM_S2,
    SCAN_HOLD_END_S,
    SCAN_SETTLE_S,
    SIDES,
    SWEEP_ACCEL_MM_S2,
    SWEEP_FIRST_SIDE,
    SWEEP_HALF_WIDTH_MM,
    SWEEP_SETPOINT_N,
    SWEEP_SPEED_MM_S,
    optimal_setpoint_n,
)

Vec3 = tuple[float, float, float]

UP = np.array([0.0, 0.0, 1.0])
"""Base +z: the probe axis points the other way, into the patient."""


def _vec3(value: Any, name: str) -> Vec3:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be three numbers (x, y, z), not {value!r}") from None
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise ConfigError(f"{name} must be three finite numbers (x, y, z), not {value!r}")
    return (out[0], out[1], out[2])


@dataclass(frozen=True)
class CaptureProtocol(Config):
    """One transverse scan (and the paramedian sweep that may follow it), as the capture driver runs it."""

    DICT_LISTS: ClassVar[bool] = True

    start_position_m: Vec3
    """Probe position to start from, over the sacrum and a few mm above the skin [m, robot base frame]."""
    scan_direction: Vec3 = (0.0, 1.0, 0.0)
    """Unit vector of travel in the base frame (cranially along the spine); horizontal within 0.2."""
    length_mm: float = 200.0
    speed_mm_s: float = OPTIMAL_SPEED_MM_S
    force_setpoint_n: float = LOW_SETPOINT_N
    """Contact force along the probe axis [N]; `for_bmi` picks it by the paper's rule."""
    paramedian_rotation_deg: float = PARAMEDIAN_ROTATION_DEG
    """Rotation about the probe z axis (right-handed, z into the patient) before the facet sweep [deg]."""
    accel_mm_s2: float = SCAN_ACCEL_MM_S2
    settle_s: float = SCAN_SETTLE_S
    """Time in contact at the set point before moving (recorded, as in the simulator)."""
    hold_end_s: float = SCAN_HOLD_END_S
    approach_speed_mm_s: float = 10.0
    """Speed of moves in the air and of the descent to the skin [mm/s]."""
    contact_threshold_n: float = 1.0
    """Contact is made when the force along the probe axis exceeds this [N]."""
    max_descent_mm: float = 60.0
    """How far below the start the probe may descend looking for the skin [mm]."""
    retract_mm: float = 20.0
    """Lift-off after the scan [mm]."""
    turn_rate_deg_s: float = 15.0
    """Rate of the probe's turn before the paramedian sweep [deg/s]."""
    force_gain_mm_s_n: float = 6.0
    """Admittance gain of the z force loop [mm/s per N]: about 2π × 2.5 Hz / 2.5 N/mm of tissue."""
    control_rate_hz: float = 100.0
    sweep_half_width_mm: float = SWEEP_HALF_WIDTH_MM
    sweep_speed_mm_s: float = SWEEP_SPEED_MM_S
    sweep_setpoint_n: float = SWEEP_SETPOINT_N
    sweep_accel_mm_s2: float = SWEEP_ACCEL_MM_S2
    sweep_first_side: str = SWEEP_FIRST_SIDE
    """The subject's side ('right' or 'left') the facet sweep starts on and crosses first (recorded in the
    sweep's metadata as `sweep_first_side`)."""
    bmi: float | None = None
    """The subject's BMI [kg/m²] when known (recorded in the metadata)."""
    name: str = "custom"

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_position_m", _vec3(self.start_position_m, "start_position_m"))
        direction = _vec3(self.scan_direction, "scan_direction")
        norm = math.sqrt(sum(v * v for v in direction))
        if abs(norm - 1.0) > 1e-3:
            raise ConfigError(f"scan_direction must be a unit vector, not {direction} (norm {norm:.4g})")
        if abs(direction[2]) > 0.2:
            raise ConfigError(
                f"scan_direction {direction} is not horizontal (z = {direction[2]:.3g}); the force is "
                "controlled along the base vertical, so the scan must run across it"
            )
        object.__setattr__(self, "scan_direction", direction)
        positive = (
            "length_mm",
            "speed_mm_s",
            "force_setpoint_n",
            "accel_mm_s2",
            "approach_speed_mm_s",
            "turn_rate_deg_s",
            "contact_threshold_n",
            "max_descent_mm",
            "force_gain_mm_s_n",
            "control_rate_hz",
            "sweep_half_width_mm",
            "sweep_speed_mm_s",
            "sweep_setpoint_n",
            "sweep_accel_mm_s2",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number, not {value!r}")
        for name in ("settle_s", "hold_end_s", "retract_mm"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be zero or positive, not {value!r}")
        if self.contact_threshold_n >= min(self.force_setpoint_n, self.sweep_setpoint_n):
            raise ConfigError(
                f"contact_threshold_n ({self.contact_threshold_n:g} N) must be below the set points "
                f"({self.force_setpoint_n:g} N scan, {self.sweep_setpoint_n:g} N sweep)"
            )
        if not -180.0 <= self.paramedian_rotation_deg <= 180.0:
            raise ConfigError(
                f"paramedian_rotation_deg must lie in [-180, 180], not {self.paramedian_rotation_deg:g}"
            )
        if self.sweep_first_side not in SIDES:
            raise ConfigError(f"sweep_first_side must be 'right' or 'left', not {self.sweep_first_side!r}")
        if not 10.0 <= self.control_rate_hz <= 1000.0:
            raise ConfigError(f"control_rate_hz must lie in 10..1000 Hz, not {self.control_rate_hz:g}")
        if self.bmi is not None and not 10.0 <= self.bmi <= 60.0:
            raise ConfigError(f"bmi must lie in 10..60 kg/m², not {self.bmi:g}")

    @classmethod
    def for_bmi(
        cls, bmi: float, start_position_m: Vec3, *, force_setpoint_n: float | None = None, **overrides: Any
    ) -> CaptureProtocol:
        """The paper's protocol for a subject: the set point from BMI (10 N below 23, 15 N from 23) unless
        given, 20 mm/s unless `speed_mm_s` is given; other fields as keyword overrides."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(f"unknown capture protocol field(s): {', '.join(unknown)}")
        if not (isinstance(bmi, int | float) and math.isfinite(bmi) and 10.0 <= bmi <= 60.0):
            raise ConfigError(f"bmi must lie in 10..60 kg/m², not {bmi!r}")
        setpoint = optimal_setpoint_n(bmi) if force_setpoint_n is None else force_setpoint_n
        paper_speed = overrides.get("speed_mm_s", OPTIMAL_SPEED_MM_S) == OPTIMAL_SPEED_MM_S
        name = "paper" if force_setpoint_n is None and paper_speed else "custom"
        return cls(
            start_position_m=start_position_m,
            force_setpoint_n=setpoint,
            bmi=float(bmi),
            name=overrides.pop("name", name),
            **overrides,
        )

    def with_changes(self, **changes: Any) -> CaptureProtocol:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    @property
    def start(self) -> FloatArray:
        return np.asarray(self.start_position_m, dtype=np.float64)

    @property
    def direction(self) -> FloatArray:
        """The scan direction, normalised."""
        d = np.asarray(self.scan_direction, dtype=np.float64)
        return np.asarray(d / np.linalg.norm(d))

    @property
    def left_direction(self) -> FloatArray:
        """The prone subject's left in the base frame: up × the (cranial) scan direction, horizontal, unit."""
        left = np.cross(UP, self.direction)
        return np.asarray(left / np.linalg.norm(left))

    @property
    def sweep_direction(self) -> FloatArray:
        """The facet sweep's direction of travel in the base frame: across the back from `sweep_first_side`
        towards the other side (towards the left when the sweep starts on the right)."""
        toward_left = self.sweep_first_side == SIDES[0]
        return np.asarray(self.left_direction if toward_left else -self.left_direction)

    @property
    def end_position_m(self) -> FloatArray:
        """Where the scan ends (at the start's height) [m]."""
        return self.position_along(self.length_mm)

    def position_along(self, s_mm: float) -> FloatArray:
        """The point `s_mm` along the scan line from the start, at the start's height [m]."""
        return np.asarray(self.start + self.direction * s_mm * 1e-3)

    def describe(self) -> dict[str, Any]:
        """A JSON-ready record of every field (written into the session metadata)."""
        return self.to_dict()

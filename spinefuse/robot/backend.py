"""What the capture driver needs from a robot: its state, samples and frames, velocity commands, a stop.

Conventions (data_schema): times are int64 ns on the backend's clock; `t_ns` is the sample's own stamp
(the header stamp), `recv_ns` when the driver received it (the MCAP log time). Pose: the probe in the robot
base frame, position [m] and unit quaternion (x, y, z, w); the probe's z axis points into the patient.
Wrench: force [N] and torque [N·m] in the sensor frame as the sensor reports them; `contact_force_n` is the
backend's reading of the contact force along the probe axis (positive when pressing), since only the
backend knows its sensor's sign convention.

Time passes only in `wait()`: a simulated backend integrates its physics there, a real one spins its
middleware. The driver calls `wait()` in short steps and checks every sample it gets in between.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy.typing as npt

from ..arrays import FloatArray


class PoseSample(NamedTuple):
    t_ns: int
    recv_ns: int
    position_m: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float]


class WrenchSample(NamedTuple):
    t_ns: int
    recv_ns: int
    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float]


class CapturedFrame(NamedTuple):
    """One B-mode frame from the frame grabber: H×W uint8 (mono8) or uint16."""

    t_ns: int
    recv_ns: int
    image: npt.NDArray[Any]


class Samples(NamedTuple):
    """Pose and wrench samples that arrived since the previous `RobotBackend.samples()` call."""

    poses: list[PoseSample]
    wrenches: list[WrenchSample]


class RobotState(NamedTuple):
    """The latest state: pose, wrench, the probe's velocity in the base frame and the contact force."""

    t_ns: int
    position_m: FloatArray
    orientation_xyzw: FloatArray
    force_n: FloatArray
    torque_nm: FloatArray
    velocity_m_s: FloatArray
    contact_force_n: float


@dataclass(frozen=True)
class BackendInfo:
    """Who records: written into the session metadata (data_schema `robot`, `sensor`, `probe`, …)."""

    name: str
    robot_model: str
    controller: str
    sensor_model: str
    base_frame_id: str = "base"
    sensor_frame_id: str = "ft_sensor"
    probe: dict[str, Any] = field(default_factory=dict)
    """The transverse probe (data_schema `probe`)."""
    sweep_probe: dict[str, Any] | None = None
    """The probe of paramedian sweeps, when another one (default: `probe`, turned paramedian-sagittal)."""
    simulated: bool = False
    simulator: dict[str, Any] | None = None
    subject: dict[str, Any] | None = None
    """Subject fields a backend knows (the simulator's subject: `subject_id`, `bmi`, `sex`, extras)."""


@runtime_checkable
class RobotBackend(Protocol):
    """A robot with a probe, an F/T sensor and a frame grabber, driven by Cartesian twist commands."""

    @property
    def info(self) -> BackendInfo: ...

    def now_ns(self) -> int:
        """The backend clock [ns]."""
        ...

    def state(self) -> RobotState:
        """The latest pose and wrench."""
        ...

    def samples(self) -> Samples:
        """Every pose and wrench sample received since the previous call, in time order."""
        ...

    def frames(self) -> Sequence[CapturedFrame]:
        """Every frame grabbed since the previous call, in time order."""
        ...

    def command_twist(self, linear_m_s: FloatArray, angular_rad_s: FloatArray) -> None:
        """Cartesian velocity of the probe in the base frame [m/s, rad/s]; held until the next command."""
        ...

    def stop(self) -> None:
        """Stop moving now (zero twist)."""
        ...

    def wait(self, duration_s: float) -> None:
        """Let `duration_s` pass (simulate it, or spin the middleware for it)."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class TruthSource(Protocol):
    """A backend that knows the ground truth (the simulator): labels per data_schema for a recorded span."""

    def truth_labels(
        self, start_ns: int, end_ns: int, first_position_m: FloatArray, direction: FloatArray
    ) -> dict[str, Any] | None: ...

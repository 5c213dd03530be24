"""What a capture is asked for, and the defaults each backend fills in.

`CaptureSetup` holds the choices of `spinefuse capture` (backend, subject BMI or set point, speed, the line
to scan, frame size, target level); `open_capture_backend` opens its robot (the simulated one over a drawn
subject, or ROS 2 with a frame grabber) and `setup_protocol` turns the choices into a `CaptureProtocol`:

- ``sim``: the subject's BMI when none is given; the line starts over the sacrum, runs along the simulated
  spine and ends just past L1.
- ``ros2``: a BMI or a set point must be given, and the start point (over the sacrum, robot base frame
  [m]); the direction defaults to +y of the base frame and the length to 200 mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..config import Config
from ..errors import ConfigError
from ..levels.scheme import LEVELS
from ..protocol import OPTIMAL_SPEED_MM_S
from ..sim.anatomy import check_bmi, sample_subject
from .backend import RobotBackend
from .protocol import CaptureProtocol, Vec3
from .sim_backend import SimBackend, SimBackendConfig

CAPTURE_BACKENDS: tuple[str, ...] = ("sim", "ros2")
"""`sim`: the simulated robot and subject; `ros2`: a real robot through lbr_fri_ros2_stack."""
REAL_DIRECTION: Vec3 = (0.0, 1.0, 0.0)
"""Scan direction [unit vector, robot base frame] with a real robot when none is given."""
REAL_LENGTH_MM = 200.0
"""Scan length [mm] with a real robot when none is given."""
SIM_SUBJECT_ID = "SIM-01"
"""Subject id of the simulated subject a `sim` capture draws."""


@dataclass(frozen=True)
class CaptureSetup(Config):
    """The choices of one capture; None: the backend's default (see the module docstring)."""

    backend: str = "sim"
    bmi: float | None = None
    """Subject BMI [kg/m²]: picks the set point (10 N below 23, 15 N from 23); sim: drawn when None."""
    setpoint_n: float | None = None
    """Force set point [N]; None: from the BMI."""
    speed_mm_s: float = OPTIMAL_SPEED_MM_S
    length_mm: float | None = None
    start_m: Vec3 | None = None
    """Start point over the sacrum [m, robot base frame]."""
    direction: Vec3 | None = None
    """Scan direction [unit vector, robot base frame]."""
    frame_size: tuple[int, int] = (800, 600)
    """Frame width and height [px]."""
    seed: int = 0
    grabber: int | str = 0
    """ros2: the OpenCV frame grabber's device index or path."""
    target: str | None = None
    """Then locate this level (L5…L1) and sweep there (upper case)."""

    def __post_init__(self) -> None:
        if self.backend not in CAPTURE_BACKENDS:
            raise ConfigError(f"unknown backend {self.backend!r} (one of: {', '.join(CAPTURE_BACKENDS)})")
        if self.target is not None:
            if self.target.upper() not in LEVELS:
                raise ConfigError(f"--target must be one of {', '.join(LEVELS)}, not {self.target!r}")
            object.__setattr__(self, "target", self.target.upper())
        if self.bmi is None and self.setpoint_n is None and self.backend != "sim":
            raise ConfigError("give --bmi (the set point follows from it) or --setpoint")
        if self.backend == "sim" and self.bmi is not None:
            check_bmi(self.bmi, "--bmi")


def open_capture_backend(setup: CaptureSetup) -> tuple[RobotBackend, SimBackend | None]:
    """The robot of `setup` and, for `sim`, the same object as a `SimBackend` (its subject and spine give
    the defaults). The caller closes the robot."""
    if setup.backend == "sim":
        subject = sample_subject(np.random.default_rng(setup.seed), SIM_SUBJECT_ID, bmi=setup.bmi)
        sim = SimBackend(subject, SimBackendConfig(frame_size=setup.frame_size), seed=setup.seed)
        return sim, sim
    from .grabber import VideoCaptureGrabber
    from .ros2_backend import Ros2Backend, Ros2Config

    width, height = setup.frame_size
    ros = Ros2Backend(Ros2Config())  # a ConfigError where ROS 2 is missing, before the grabber opens
    try:
        ros.attach_grabber(VideoCaptureGrabber(setup.grabber, width=width, height=height, clock=ros.now_ns))
    except Exception:
        ros.close()
        raise
    return ros, None


def _vec3(values: npt.ArrayLike) -> Vec3:
    x, y, z = (float(v) for v in np.asarray(values, dtype=np.float64).reshape(3))
    return (x, y, z)


def setup_protocol(setup: CaptureSetup, sim: SimBackend | None = None) -> CaptureProtocol:
    """The scan protocol of `setup`, the backend's defaults filled in (`sim`: from the simulated subject)."""
    bmi = setup.bmi
    if sim is not None:
        bmi = sim.subject.bmi if bmi is None else bmi
        start = setup.start_m if setup.start_m is not None else _vec3(sim.position_over(0.0))
        direction = setup.direction if setup.direction is not None else _vec3(sim.spine_direction)
        length_mm = setup.length_mm if setup.length_mm is not None else float(round(sim.scan_length_mm))
    else:
        if setup.start_m is None:
            raise ConfigError("--start x,y,z is needed with a real robot (a point over the sacrum)")
        start = setup.start_m
        direction = setup.direction if setup.direction is not None else REAL_DIRECTION
        length_mm = setup.length_mm if setup.length_mm is not None else REAL_LENGTH_MM
    if bmi is not None:
        return CaptureProtocol.for_bmi(
            bmi,
            start,
            force_setpoint_n=setup.setpoint_n,
            scan_direction=direction,
            length_mm=length_mm,
            speed_mm_s=setup.speed_mm_s,
        )
    if setup.setpoint_n is None:
        raise ConfigError("give --bmi (the set point follows from it) or --setpoint")
    return CaptureProtocol(
        start_position_m=start,
        scan_direction=direction,
        length_mm=length_mm,
        speed_mm_s=setup.speed_mm_s,
        force_setpoint_n=setup.setpoint_n,
    )


def default_sweep_path(scan_path: str | Path, level: str) -> Path:
    """Where the facet sweep at `level` goes when no file is given: ``<scan>-sweep-<level>.mcap`` beside
    the scan."""
    path = Path(scan_path)
    return path.with_name(f"{path.stem}-sweep-{level}.mcap")

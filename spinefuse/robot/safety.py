"""Safety limits of a capture, checked by the driver on every command and every sample (not by a backend).

Rules:

* force: a measured force whose norm exceeds `max_force_n` is a hard stop;
* workspace: a move to a target outside the box is refused before the robot moves; a measured pose
  outside the box is a hard stop;
* speed: a commanded linear speed above `max_speed_mm_s` (angular above `max_angular_speed_deg_s`) is
  clamped to the cap, keeping its direction, and logged;
* watchdog: a moving robot that receives no command for longer than `watchdog_s` is a hard stop.

A hard stop is latched: the backend is commanded to stop, `SafetyStop` is raised with the reason and the
values, and every later command is refused until `SafetyMonitor.reset()` (an operator's decision).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..config import Config
from ..errors import ConfigError, SafetyStop
from ..log import logger
from .protocol import Vec3


@dataclass(frozen=True)
class SafetyLimits(Config):
    """What the driver lets the robot do. The workspace box is in the robot base frame [m]."""

    DICT_LISTS: ClassVar[bool] = True

    max_force_n: float = 25.0
    max_speed_mm_s: float = 50.0
    """Cap on the commanded linear speed [mm/s] (the paper scans at 12 to 40 mm/s)."""
    max_angular_speed_deg_s: float = 30.0
    workspace_min_m: Vec3 = (0.2, -0.6, 0.0)
    workspace_max_m: Vec3 = (0.9, 0.6, 0.8)
    watchdog_s: float = 0.2
    """Longest silence of the command stream while moving [s] (lbr_ros2_control's twist timeout)."""

    def __post_init__(self) -> None:
        for name in ("max_force_n", "max_speed_mm_s", "max_angular_speed_deg_s", "watchdog_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"safety limit {name} must be a positive number, not {value!r}")
        lo = tuple(float(v) for v in self.workspace_min_m)
        hi = tuple(float(v) for v in self.workspace_max_m)
        if len(lo) != 3 or len(hi) != 3 or not all(math.isfinite(v) for v in lo + hi):
            raise ConfigError("the workspace box needs three finite numbers for its min and its max corner")
        if not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise ConfigError(f"workspace min {lo} must be below max {hi} on every axis")
        object.__setattr__(self, "workspace_min_m", lo)
        object.__setattr__(self, "workspace_max_m", hi)

    def contains(self, position_m: npt.ArrayLike) -> bool:
        p = np.asarray(position_m, dtype=np.float64)
        return bool(
            np.all(np.isfinite(p))
            and np.all(p >= np.asarray(self.workspace_min_m))
            and np.all(p <= np.asarray(self.workspace_max_m))
        )

    def describe(self) -> dict[str, Any]:
        """A JSON-ready record of every field (written into the session metadata)."""
        return self.to_dict()


def _fmt(p: npt.ArrayLike) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in np.asarray(p, dtype=np.float64)) + ") m"


class SafetyMonitor:
    """Checks commands and samples against `SafetyLimits`; latches the first hard stop.

    The monitor decides; the driver (`spinefuse.robot.driver.RobotDriver`) acts on its decisions by
    stopping the backend. Times are the backend clock [ns].
    """

    def __init__(self, limits: SafetyLimits | None = None) -> None:
        self.limits = limits or SafetyLimits()
        self.tripped: SafetyStop | None = None
        self.clamped_commands = 0
        self.max_force_seen_n = 0.0
        self._last_command_ns: int | None = None
        self._moving = False
        self._clamping = False

    # ------------------------------------------------------------------ commands
    def check_target(self, position_m: npt.ArrayLike, what: str = "target") -> None:
        """Refuse a target outside the workspace (nothing moves, nothing is latched)."""
        if not self.limits.contains(position_m):
            raise SafetyStop(
                "workspace",
                f"{what} {_fmt(position_m)} is outside the workspace box "
                f"{_fmt(self.limits.workspace_min_m)} .. {_fmt(self.limits.workspace_max_m)}; refused",
            )

    def filter_twist(
        self, linear_m_s: npt.ArrayLike, angular_rad_s: npt.ArrayLike, now_ns: int
    ) -> tuple[FloatArray, FloatArray]:
        """The twist to send: refused after a hard stop, clamped to the speed caps; arms the watchdog."""
        if self.tripped is not None:
            raise SafetyStop(
                "latched",
                f"the robot is stopped after an earlier safety stop ({self.tripped.detail}); reset first",
            )
        v = np.asarray(linear_m_s, dtype=np.float64).reshape(3)
        w = np.asarray(angular_rad_s, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
            raise self.trip("command", f"non-finite twist command {v.tolist()} m/s, {w.tolist()} rad/s")
        speed_mm_s = float(np.linalg.norm(v)) * 1e3
        rate_deg_s = math.degrees(float(np.linalg.norm(w)))
        cap_v, cap_w = self.limits.max_speed_mm_s, self.limits.max_angular_speed_deg_s
        clamped = False
        if speed_mm_s > cap_v:
            v = v * (cap_v / speed_mm_s)
            clamped = True
        if rate_deg_s > cap_w:
            w = w * (cap_w / rate_deg_s)
            clamped = True
        if clamped:
            self.clamped_commands += 1
            if not self._clamping:  # once per run of clamped commands, not 100 times a second
                logger.warning(
                    "commanded speed %.1f mm/s, %.1f deg/s clamped to the caps %.1f mm/s, %.1f deg/s",
                    speed_mm_s,
                    rate_deg_s,
                    cap_v,
                    cap_w,
                )
        self._clamping = clamped
        self._last_command_ns = int(now_ns)
        self._moving = bool(np.any(v != 0.0) or np.any(w != 0.0))
        return v, w

    def on_stop(self) -> None:
        """The robot was told to stop: the watchdog is disarmed."""
        self._moving = False
        self._clamping = False

    # ------------------------------------------------------------------ samples
    def check_force(self, force_n: npt.ArrayLike, t_ns: int) -> None:
        norm = float(np.linalg.norm(np.asarray(force_n, dtype=np.float64)))
        if not math.isfinite(norm):
            raise self.trip("force", f"non-finite force reading at t = {t_ns} ns")
        self.max_force_seen_n = max(self.max_force_seen_n, norm)
        if norm > self.limits.max_force_n:
            raise self.trip(
                "force",
                f"force {norm:.1f} N exceeds the limit {self.limits.max_force_n:g} N",
                force_n=norm,
                limit_n=self.limits.max_force_n,
                t_ns=float(t_ns),
            )

    def check_position(self, position_m: npt.ArrayLike, t_ns: int) -> None:
        if not self.limits.contains(position_m):
            p = np.asarray(position_m, dtype=np.float64)
            raise self.trip(
                "workspace",
                f"the probe at {_fmt(p)} left the workspace box "
                f"{_fmt(self.limits.workspace_min_m)} .. {_fmt(self.limits.workspace_max_m)}",
                x_m=float(p[0]),
                y_m=float(p[1]),
                z_m=float(p[2]),
            )

    def check_watchdog(self, now_ns: int) -> None:
        if not self._moving or self._last_command_ns is None:
            return
        silent_s = (int(now_ns) - self._last_command_ns) / 1e9
        if silent_s > self.limits.watchdog_s:
            raise self.trip(
                "watchdog",
                f"no command for {silent_s:.3f} s while moving (watchdog {self.limits.watchdog_s:g} s)",
                silent_s=silent_s,
                watchdog_s=self.limits.watchdog_s,
            )

    # ------------------------------------------------------------------ latch
    def trip(self, reason: str, message: str, **values: float) -> SafetyStop:
        """Latch a hard stop and return the exception to raise (the caller stops the robot)."""
        stop = SafetyStop(reason, message, **values)
        if self.tripped is None:
            self.tripped = stop
            logger.error("%s", stop)
        self._moving = False
        return stop

    def reset(self) -> None:
        """Clear a latched stop (an operator's decision once the cause is understood)."""
        self.tripped = None
        self._last_command_ns = None
        self._moving = False

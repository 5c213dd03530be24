"""The guarded robot: every command and every sample passes the `SafetyMonitor` before anything else.

`RobotDriver` wraps a `RobotBackend`. Commands are filtered (refused after a stop, clamped to the speed
caps, targets checked against the workspace); while time passes (`wait`), each new wrench and pose sample is
checked (force limit, workspace) and the command watchdog is checked after every step. A violation stops the
backend at once and raises `SafetyStop`. Samples and frames that pass go to the attached sink (a recorder).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..errors import SafetyStop
from ..log import logger
from .backend import CapturedFrame, RobotBackend, RobotState, Samples
from .safety import SafetyLimits, SafetyMonitor

Sink = Callable[[Samples, Sequence[CapturedFrame]], None]

_ZERO = np.zeros(3)


class RobotDriver:
    """A backend behind the safety monitor. Use `command_twist`, `wait` and `stop`; never the backend."""

    def __init__(
        self, backend: RobotBackend, limits: SafetyLimits | None = None, monitor: SafetyMonitor | None = None
    ) -> None:
        self.backend = backend
        self.monitor = monitor or SafetyMonitor(limits)
        self.limits = self.monitor.limits
        self.sink: Sink | None = None
        self._check_step_s = min(0.01, self.limits.watchdog_s / 4)

    # ------------------------------------------------------------------ reading
    def now_ns(self) -> int:
        return self.backend.now_ns()

    def state(self) -> RobotState:
        return self.backend.state()

    # ------------------------------------------------------------------ commanding
    def command_twist(
        self, linear_m_s: npt.ArrayLike, angular_rad_s: npt.ArrayLike = _ZERO
    ) -> tuple[FloatArray, FloatArray]:
        """Send a (filtered) twist; returns what was sent."""
        v, w = self.monitor.filter_twist(linear_m_s, angular_rad_s, self.backend.now_ns())
        try:
            self.backend.command_twist(v, w)
        except Exception:
            self.halt()
            raise
        return v, w

    def check_target(self, position_m: npt.ArrayLike, what: str = "target") -> None:
        self.monitor.check_target(position_m, what)

    def stop(self) -> None:
        """Command zero velocity (a normal stop; nothing latched)."""
        self.monitor.on_stop()
        self.backend.stop()

    def halt(self) -> None:
        """Stop after a violation; the stop command itself must not mask the original error."""
        self.monitor.on_stop()
        try:
            self.backend.stop()
        except Exception as exc:  # the original failure is what the caller must see
            logger.error("stopping the robot failed: %s", exc)

    # ------------------------------------------------------------------ time
    def wait(self, duration_s: float) -> None:
        """Let time pass in short steps, checking every sample and the watchdog after each."""
        remaining = float(duration_s)
        while remaining > 1e-12:
            step = min(remaining, self._check_step_s)
            self.backend.wait(step)
            remaining -= step
            self.poll()

    def poll(self) -> None:
        """Check and forward what arrived; stop the backend and raise `SafetyStop` on a violation."""
        samples = self.backend.samples()
        frames = self.backend.frames()
        try:
            for w in samples.wrenches:
                self.monitor.check_force(w.force_n, w.t_ns)
            for p in samples.poses:
                self.monitor.check_position(p.position_m, p.t_ns)
            self.monitor.check_watchdog(self.backend.now_ns())
        except SafetyStop:
            self.halt()
            raise
        if self.sink is not None:
            self.sink(samples, frames)

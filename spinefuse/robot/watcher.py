"""Watching a recorded line as it runs: what `scan_line` offers an online observer.

A `LineWatcher` gets every sample and frame the recorder writes (through `Tee`, the driver's sink while
the line runs), is asked at each control step whether the line should end there, and is told when the
line has ended (after its hold). `robot.online.TargetWatcher` is the one that stops a scan at a level.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from .backend import CapturedFrame, Samples
from .recorder import Recorder


class LineWatcher(Protocol):
    """Sees a recorded line as it runs (a driver sink), may end it (`should_stop`), hears its end."""

    def __call__(self, samples: Samples, frames: Sequence[CapturedFrame]) -> None: ...

    def should_stop(self) -> bool:
        """Whether the line should end here (asked at each control step of the motion)."""
        ...

    def finish(self) -> None:
        """The line has ended (its hold done, the recording paused)."""
        ...

    def describe(self) -> dict[str, Any]:
        """What the watcher found, for the recording's metadata (`extra.online`)."""
        ...


class Tee:
    """A driver sink feeding the recorder and, with what it records, the watcher."""

    def __init__(self, recorder: Recorder, watcher: LineWatcher) -> None:
        self.recorder, self.watcher = recorder, watcher

    def __call__(self, samples: Samples, frames: Sequence[CapturedFrame]) -> None:
        self.recorder(samples, frames)
        if self.recorder.recording:
            self.watcher(samples, frames)

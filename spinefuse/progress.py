"""The progress-callback signatures of spinefuse, one name each.

Long-running library functions take an optional ``progress`` callback of one of these shapes and call it
as the work advances; the CLI passes one that updates its progress bar."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

CountProgress = Callable[[int, int], None]
"""``progress(done, total)``: items (frames, sessions, files) done out of `total`."""

StageProgress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``: the named stage and its items done out of `total`."""

DistanceProgress = Callable[[float, float], None]
"""``progress(done_mm, total_mm)``: distance travelled along a scan line [mm] out of its length."""

StageDistanceProgress = Callable[[str, float, float], None]
"""``progress(stage, done_mm, total_mm)``: the named stage (scanning, sweeping) and its distance [mm]."""

Outcome = TypeVar("Outcome")

OutcomeProgress = Callable[[Outcome, int, int], None]
"""``progress(outcome, done, total)``: called with each item's outcome as it finishes (a cohort run's
sessions: ``OutcomeProgress[SessionOutcome]``)."""

"""The records of a cohort run: a session to analyse (`CohortTask`), what every session of a run shares
(`CohortJob`), what became of one session (`SessionOutcome`) and of the whole run (`CohortRun`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from ..analyze import AnalyzeOptions
from ..config import Config
from .cache import SESSIONS_DIR

Status = Literal["computed", "cached", "failed"]


@dataclass(frozen=True)
class CohortTask(Config):
    """One session of the manifest to analyse, with what the tables need to know of it (its record: every
    field but `index`)."""

    DICT_OMIT: ClassVar[tuple[str, ...]] = ("index",)

    index: int
    """Position in the manifest (outcomes keep the manifest's order)."""
    session_id: str
    subject_id: str
    path: Path
    dataset: int | str | None = None
    split: str | None = None
    """The manifest split (subject-level) the session's subject is in; None when in none."""
    bmi: float | None = None
    force_setpoint_n: float | None = None
    speed_mm_s: float | None = None


@dataclass(frozen=True)
class CohortJob:
    """What every session of a run shares (sent with each task)."""

    out_dir: Path
    bundle_dir: Path
    options: AnalyzeOptions
    config_sha256: str
    models_sha256: str
    threads: int | None = None
    """Torch threads of the process while a session runs (None: as they are)."""
    restore_threads: bool = True
    """Restore the torch thread count after each session (serial runs in the caller's process)."""


@dataclass(frozen=True)
class SessionOutcome:
    """What became of one session."""

    task: CohortTask
    status: Status
    error: str | None = None
    key: str | None = None
    result_dir: Path | None = None
    simulated: bool | None = None
    seconds: float = 0.0
    worker: tuple[int, int] | None = None
    """Who ran it: (process id, bundles that process had loaded by then: 1 for a warm worker); None when it
    was cached or failed before the models were needed. Not in run.json (executor-dependent)."""

    @property
    def session_id(self) -> str:
        return self.task.session_id

    @property
    def path(self) -> Path:
        return self.task.path

    @property
    def ok(self) -> bool:
        return self.status != "failed"

    def to_dict(self) -> dict[str, Any]:
        return self.task.to_dict() | {
            "status": self.status,
            "error": self.error,
            "key": self.key,
            "result": None if self.result_dir is None else f"{SESSIONS_DIR}/{self.result_dir.name}",
            "simulated": self.simulated,
            "seconds": round(self.seconds, 3),
        }


@dataclass(frozen=True)
class CohortRun:
    """A finished run: every selected session's outcome (manifest order) and where the summary is."""

    manifest: Path
    out_dir: Path
    models: Path
    executor: str
    outcomes: tuple[SessionOutcome, ...]
    summary: Path
    wall_s: float
    selection: dict[str, Any] = field(default_factory=dict)

    def _with(self, status: Status) -> tuple[SessionOutcome, ...]:
        return tuple(o for o in self.outcomes if o.status == status)

    @property
    def computed(self) -> tuple[SessionOutcome, ...]:
        return self._with("computed")

    @property
    def cached(self) -> tuple[SessionOutcome, ...]:
        return self._with("cached")

    @property
    def failed(self) -> tuple[SessionOutcome, ...]:
        return self._with("failed")

    @property
    def counts(self) -> dict[str, int]:
        return {s: len(self._with(s)) for s in ("computed", "cached", "failed")}

    @property
    def ok(self) -> bool:
        """Whether at least one session has a result."""
        return any(o.ok for o in self.outcomes)

    @property
    def sessions_per_min(self) -> float:
        """Sessions (computed, cached or failed) per minute of the run's wall time."""
        return 60.0 * len(self.outcomes) / self.wall_s if self.wall_s > 0 else float("inf")

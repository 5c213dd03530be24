"""`run_cohort`: `analyze` over every session of a cohort manifest, cached, on one machine or a cluster.

Each session is one task, `process_session(task, job)` (`worker`): hash its recording, reuse its result
when the cache holds a complete one for the same key (`cache`), else analyse it with the bundle's models
and write its report folder atomically. The same function runs on every executor (`executors`), so the
results do not depend on which one ran them:

- serial (`workers=1`, no `scheduler`): in this process, with the bundle loaded here;
- a local process pool (`workers` > 1): `concurrent.futures.ProcessPoolExecutor` ('spawn' processes, safe
  with torch); each worker process loads the bundle once, in its initializer;
- Dask distributed (`scheduler` = "tcp://host:8786" or a `distributed.Client`): each worker process loads
  the bundle once, on its first session. Every worker must reach the manifest's recordings, the bundle and
  `out_dir` under the same paths (a shared filesystem) and have spinefuse installed.

A session that cannot be analysed (unreadable recording, no probe pose, …: a `SpinefuseError`) is recorded
as failed with the error's message and the run goes on; so is an unexpected exception in one session (as an
internal error). What the run did is written to ``OUT/run.json``: per session computed, cached or failed,
its split, the configuration and model hashes (the records in `records`); `spinefuse.cohort.aggregate`
tabulates from it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..analyze import AnalyzeOptions
from ..errors import ConfigError
from ..fsutil import write_json
from ..fusion.bundle import load_bundle, models_sha256
from ..io.manifest import Manifest, read_manifest
from ..models.scoring import reusing_runners
from ..progress import OutcomeProgress
from ..report import json_ready
from ..versions import software_versions
from .cache import SESSIONS_DIR, config_document, config_sha256, session_dirname
from .executors import run_dask, run_pool
from .records import CohortJob, CohortRun, CohortTask, SessionOutcome
from .worker import process_session, remember_bundle

if TYPE_CHECKING:
    from distributed import Client

    from ..signals.settings import SignalSettings

SUMMARY_FILE = "run.json"
RUN_KIND = "spinefuse-cohort-run"


def select_tasks(
    manifest: Manifest, *, dataset: int | str | None = None, split: str | None = None
) -> list[CohortTask]:
    """The manifest's sessions as tasks (optionally of one dataset and/or one split), each with the split
    its subject is in."""
    if split is not None and split not in manifest.splits:
        names = ", ".join(manifest.splits) or "none"
        raise ConfigError(f"{manifest.path}: no split named {split!r} (splits: {names})")
    split_of = {subject: name for name, members in manifest.splits.items() for subject in members}
    tasks: list[CohortTask] = []
    seen: dict[str, str] = {}
    for index, s in enumerate(manifest.sessions):
        folder = session_dirname(s.session_id)
        if folder in seen:
            raise ConfigError(f"{manifest.path}: session id {s.session_id!r} is listed more than once")
        seen[folder] = s.session_id
        if dataset is not None and str(s.dataset) != str(dataset):
            continue
        if split is not None and split_of.get(s.subject_id) != split:
            continue
        tasks.append(
            CohortTask(
                index,
                s.session_id,
                s.subject_id,
                s.path,
                s.dataset,
                split_of.get(s.subject_id),
                manifest.bmi.get(s.subject_id),
                s.force_setpoint_n,
                s.speed_mm_s,
            )
        )
    return tasks


LOCK_FILE = ".run.lock"


@contextmanager
def _run_lock(out: Path) -> Iterator[None]:
    """Hold an exclusive lock on `out` for the run: two runs into one folder would remove each other's
    temporary folders. (Advisory `flock`; where the platform has none, no lock is taken.)"""
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    with (out / LOCK_FILE).open("a") as handle:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ConfigError(f"{out}: another cohort run is writing into this folder") from None
        try:
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def run_cohort(
    manifest_path: str | Path,
    bundle_dir: str | Path,
    out_dir: str | Path,
    *,
    options: AnalyzeOptions | None = None,
    workers: int = 1,
    scheduler: str | Client | None = None,
    progress: OutcomeProgress[SessionOutcome] | None = None,
    dataset: int | str | None = None,
    split: str | None = None,
    threads: int | None = None,
) -> CohortRun:
    """Analyse every session of the manifest (optionally of one `dataset` and/or one manifest `split`)
    into `out_dir`, reusing cached results; write ``out_dir/run.json``; return what happened.

    `threads`: torch threads per session. Default: as they are for a serial run, the machine's cores
    divided by `workers` for a local pool, 1 on Dask (one session per Dask thread: scale with the
    workers' ``--nworkers`` / ``--nthreads``). They do not enter the cache key.
    Raises `ConfigError` / `SchemaError` for a bad manifest, bundle, selection or scheduler, never for a
    broken session.
    """
    options = options or AnalyzeOptions()
    if workers < 1:
        raise ConfigError(f"workers must be at least 1, not {workers}")
    if scheduler is not None and workers != 1:
        raise ConfigError("give either a number of local workers or a Dask scheduler, not both")
    if threads is not None and threads < 1:
        raise ConfigError(f"threads must be at least 1, not {threads}")
    started = datetime.now(UTC)
    t0 = time.perf_counter()
    manifest = read_manifest(manifest_path)
    tasks = select_tasks(manifest, dataset=dataset, split=split)
    selection = {"dataset": dataset, "split": split}
    if not tasks:
        what = ", ".join(f"{k} {v}" for k, v in selection.items() if v is not None) or "no filter"
        raise ConfigError(f"{manifest.path}: no session to analyse ({what})")
    bundle = load_bundle(bundle_dir)
    description = bundle.describe()
    models_sha = models_sha256(description)
    bundle_root = bundle.root.resolve()
    remember_bundle(bundle, models_sha, bundle_root)

    if scheduler is not None:
        executor_threads: int | None = threads or 1
        restore = False
    elif workers > 1:
        executor_threads = threads or max(1, (os.cpu_count() or 1) // workers)
        restore = False
    else:
        executor_threads, restore = threads, True
    if executor_threads is not None:
        options = replace(options, scoring=replace(options.scoring, threads=executor_threads))
    out = Path(out_dir).resolve()
    (out / SESSIONS_DIR).mkdir(parents=True, exist_ok=True)
    job = CohortJob(
        out,
        bundle_root,
        options,
        config_sha256(options, bundle.settings),
        models_sha,
        executor_threads,
        restore,
    )

    outcomes: list[SessionOutcome] = []

    def on_done(outcome: SessionOutcome) -> None:
        outcomes.append(outcome)
        if progress:
            progress(outcome, len(outcomes), len(tasks))

    with _run_lock(out):
        if scheduler is not None:
            executor = f"dask ({run_dask(tasks, job, scheduler, on_done)})"
        elif workers > 1:
            executor = f"local process pool ({min(workers, len(tasks))} workers)"
            run_pool(tasks, job, workers, on_done)
        else:
            executor = "serial (this process)"
            with reusing_runners():
                for task in tasks:
                    on_done(process_session(task, job))
    outcomes.sort(key=lambda o: o.task.index)
    wall = time.perf_counter() - t0
    summary = _write_summary(
        out, manifest, job, bundle.settings, description, selection, executor, outcomes, started, wall
    )
    return CohortRun(manifest.path, out, bundle_root, executor, tuple(outcomes), summary, wall, selection)


def _write_summary(
    out: Path,
    manifest: Manifest,
    job: CohortJob,
    settings: SignalSettings,
    description: dict[str, Any],
    selection: dict[str, Any],
    executor: str,
    outcomes: Sequence[SessionOutcome],
    started: datetime,
    wall: float,
) -> Path:
    counts = {s: sum(1 for o in outcomes if o.status == s) for s in ("computed", "cached", "failed")}
    doc = {
        "kind": RUN_KIND,
        "version": 1,
        "manifest": str(manifest.path.resolve()),
        "models": str(job.bundle_dir),
        "models_sha256": job.models_sha256,
        "models_description": description,
        "config_sha256": job.config_sha256,
        "config": config_document(job.options, settings),
        "selection": selection,
        "splits": manifest.splits,
        "executor": executor,
        "threads_per_session": job.threads,
        "started": started.isoformat(timespec="seconds"),
        "wall_s": round(wall, 3),
        "software": software_versions(),
        "counts": counts,
        "sessions": [o.to_dict() for o in outcomes],
    }
    return write_json(out / SUMMARY_FILE, json_ready(doc), allow_nan=False)

"""`run_cohort`: `analyze` over every session of a cohort manifest, cached, on one machine or a cluster.

Each session is one task, `process_session(task, job)`: hash its recording, reuse its result when the
cache holds a complete one for the same key (`cache`), else analyse it with the bundle's models and write
its report folder atomically. The same function runs on every executor, so the results do not depend on
which one ran them:

- serial (`workers=1`, no `scheduler`): in this process, with the bundle loaded here;
- a local process pool (`workers` > 1): `concurrent.futures.ProcessPoolExecutor` ('spawn' processes, safe
  with torch); each worker process loads the bundle once, in its initializer;
- Dask distributed (`scheduler` = "tcp://host:8786" or a `distributed.Client`): each worker process loads
  the bundle once, on its first session. Every worker must reach the manifest's recordings, the bundle and
  `out_dir` under the same paths (a shared filesystem) and have spinefuse installed.

A session that cannot be analysed (unreadable recording, no probe pose, …: a `SpinefuseError`) is recorded
as failed with the error's message and the run goes on; so is an unexpected exception in one session (as an
internal error). What the run did is written to ``OUT/run.json``: per session computed, cached or failed,
its split, the configuration and model hashes; `spinefuse.cohort.aggregate` tabulates from it.
"""

from __future__ import annotations

import importlib
import os
import secrets
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from ..analyze import AnalyzeOptions, analyze_session
from ..errors import ConfigError, DocumentError, SpinefuseError
from ..fsutil import json_text, read_json, write_json, write_new_file
from ..fusion.bundle import ModelBundle, load_bundle
from ..io.fingerprint import input_sha256
from ..io.manifest import Manifest, read_manifest
from ..models.scoring import reuse_runners, reusing_runners, torch_threads
from ..report import FIGURE_MODULES, json_ready, write_report
from ..results import Analysis
from ..versions import software_versions
from .cache import (
    RESULT_FILE,
    SESSIONS_DIR,
    CacheKey,
    commit,
    config_document,
    config_sha256,
    discard,
    fresh_partial,
    is_complete,
    models_sha256,
    session_dir,
    session_dirname,
    write_key,
)

if TYPE_CHECKING:
    from distributed import Client

    from ..signals.settings import SignalSettings

Status = Literal["computed", "cached", "failed"]
SUMMARY_FILE = "run.json"
RUN_KIND = "spinefuse-cohort-run"
RESULT_KIND = "spinefuse-cohort-session"
RECORDING_FIELDS = ("session_id", "subject_id", "dataset", "bmi", "force_setpoint_n", "speed_mm_s")
"""Metadata of the recording kept in result.json: they complete what the manifest leaves out."""


@dataclass(frozen=True)
class CohortTask:
    """One session of the manifest to analyse, with what the tables need to know of it."""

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

    def to_dict(self) -> dict[str, Any]:
        return {
            "session_id": self.session_id,
            "subject_id": self.subject_id,
            "path": str(self.path),
            "dataset": self.dataset,
            "split": self.split,
            "bmi": self.bmi,
            "force_setpoint_n": self.force_setpoint_n,
            "speed_mm_s": self.speed_mm_s,
        }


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


SessionProgress = Callable[[SessionOutcome, int, int], None]
"""``progress(outcome, done, total)``: called as each session of a cohort run finishes."""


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


# --- one session (runs on any executor) -------------------------------------------------------------

_BUNDLES: dict[tuple[str, str], ModelBundle] = {}
_BUNDLES_LOCK = threading.Lock()
_LOADS = [0]
"""Bundles this process has loaded from disk (`worker_bundle` or handed over by `_remember_bundle`)."""


def worker_bundle(bundle_dir: Path, expected_sha256: str) -> ModelBundle:
    """The bundle in `bundle_dir`, loaded once per process; it must be the one the run started with."""
    cache_key = (str(bundle_dir), expected_sha256)
    with _BUNDLES_LOCK:
        bundle = _BUNDLES.get(cache_key)
        if bundle is None:
            bundle = load_bundle(bundle_dir)
            _LOADS[0] += 1
            if models_sha256(bundle.describe()) != expected_sha256:
                raise ConfigError(
                    f"{bundle_dir}: the model bundle seen here is not the one the run started with "
                    "(changed on disk, or another copy on this worker)"
                )
            _BUNDLES[cache_key] = bundle
    return bundle


def _remember_bundle(bundle: ModelBundle, sha: str, bundle_dir: Path) -> None:
    with _BUNDLES_LOCK:
        if (str(bundle_dir), sha) not in _BUNDLES:
            _LOADS[0] += 1
        _BUNDLES[(str(bundle_dir), sha)] = bundle


def naming_file(message: str, path: Path) -> str:
    """`message`, prefixed with the recording's path unless it already names it."""
    return message if str(path) in message else f"{path}: {message}"


def result_document(analysis: Analysis, task: CohortTask) -> dict[str, Any]:
    """result.json: what the cohort tables need of one analysis (no paths, times or timings, so that the
    same inputs give the same file whichever executor ran them)."""
    meta = analysis.session.get("metadata") or {}
    return {
        "kind": RESULT_KIND,
        "version": 1,
        "session_id": task.session_id,
        "input_sha256": analysis.input_sha256,
        "simulated": analysis.simulated,
        "labelled": analysis.labels is not None,
        "recording": {k: meta.get(k) for k in RECORDING_FIELDS},
        "duration_s": analysis.duration_s,
        "methods": {
            variant: {
                "name": m.name,
                "ran": m.ran,
                "reason": m.reason,
                "abstained": m.abstained,
                "levels": [level.to_dict() for level in m.levels],
                "scores": None if m.scores is None else m.scores.to_dict(),
            }
            for variant, m in analysis.methods.items()
        },
        "warnings": list(analysis.warnings),
    }


def _read_simulated(result_dir: Path) -> bool | None:
    try:
        value = read_json(result_dir / RESULT_FILE, what="session result").get("simulated")
    except DocumentError:
        return None
    return bool(value) if value is not None else None


def process_session(task: CohortTask, job: CohortJob) -> SessionOutcome:
    """Reuse or compute one session's result; never raises for a broken session (see the module)."""
    start = time.perf_counter()
    final = session_dir(job.out_dir, task.session_id)
    partial: Path | None = None

    def done(status: Status, **kw: Any) -> SessionOutcome:
        return SessionOutcome(task, status, seconds=time.perf_counter() - start, **kw)

    try:
        key = CacheKey(input_sha256(task.path), job.config_sha256, job.models_sha256)
        if is_complete(final, key):
            return done("cached", key=key.digest, result_dir=final, simulated=_read_simulated(final))
        bundle = worker_bundle(job.bundle_dir, job.models_sha256)
        partial = fresh_partial(job.out_dir, task.session_id)
        with torch_threads(job.threads, restore=job.restore_threads):
            analysis = analyze_session(task.path, bundle, job.options, background_imports=FIGURE_MODULES)
        key = replace(key, input_sha256=analysis.input_sha256)  # what was analysed, should the file change
        write_report(analysis, partial)
        doc = json_ready(result_document(analysis, task))
        write_new_file(partial / RESULT_FILE, json_text(doc, allow_nan=False).encode())
        write_key(partial, key, session_id=task.session_id, source=str(task.path))
        commit(partial, final)
        partial = None
        return done(
            "computed",
            key=key.digest,
            result_dir=final,
            simulated=analysis.simulated,
            worker=(os.getpid(), _LOADS[0]),
        )
    except SpinefuseError as exc:
        return done("failed", error=naming_file(str(exc), task.path))
    except Exception as exc:  # a bug, met on this session only: keep it from stopping the others
        return done(
            "failed",
            error=naming_file(f"internal error ({type(exc).__name__}: {exc}); please report it", task.path),
        )
    finally:
        if partial is not None:
            discard(partial)


# --- selection -----------------------------------------------------------------------------------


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


# --- executors -----------------------------------------------------------------------------------


_BLAS_LIMITS: list[Any] = []


def _limit_blas(threads: int) -> None:
    """numpy's BLAS (OpenBLAS, MKL) held to `threads` threads for the rest of this worker process: with one
    worker per core, each worker's BLAS would otherwise start a thread per core, whose idle threads spin
    against the other workers (the localisers and resizing use BLAS). Nothing without threadpoolctl."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    _BLAS_LIMITS.append(threadpool_limits(limits=threads, user_api="blas"))


def _init_pool_worker(bundle_dir: Path, expected_sha256: str, threads: int | None) -> None:
    """Initializer of a pool worker process, which stays warm for every session it is given: torch threads
    (when torch is loaded: see `models.scoring.torch_threads`; scoring sets its own) and numpy's BLAS
    threads, the bundle loaded once, and the frame CNN's runner made once (`models.scoring.reuse_runners`)."""
    reuse_runners()
    if threads is not None:
        _limit_blas(threads)
    if threads is not None and "torch" in sys.modules:
        import torch

        torch.set_num_threads(threads)
    with suppress(SpinefuseError):  # each session will report it
        worker_bundle(bundle_dir, expected_sha256)


def _run_pool(
    tasks: Sequence[CohortTask], job: CohortJob, workers: int, on_done: Callable[[SessionOutcome], None]
) -> None:
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(tasks)),
        mp_context=get_context("spawn"),
        initializer=_init_pool_worker,
        initargs=(job.bundle_dir, job.models_sha256, job.threads),
    )
    try:
        futures: dict[Future[SessionOutcome], CohortTask] = {
            pool.submit(process_session, t, job): t for t in tasks
        }
        for fut in as_completed(futures):
            try:
                outcome = fut.result()
            except BrokenProcessPool as exc:
                outcome = SessionOutcome(
                    futures[fut],
                    "failed",
                    error=naming_file(
                        f"not analysed: a worker process died ({exc or 'killed, perhaps out of memory'})",
                        futures[fut].path,
                    ),
                )
            on_done(outcome)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _distributed() -> Any:
    """`dask.distributed`, imported on first use (an optional dependency: the 'cluster' extra)."""
    try:
        return importlib.import_module("dask.distributed")
    except ImportError as exc:
        raise ConfigError(
            "running on a Dask cluster needs dask.distributed: pip install 'spinefuse[cluster]' "
            f"(or 'dask[distributed]') ({exc})"
        ) from None


def _dask_client(scheduler: str | Client) -> tuple[Any, bool]:
    """A client for `scheduler` and whether this run owns it (and closes it)."""
    distributed = _distributed()
    if not isinstance(scheduler, str):
        return scheduler, False
    try:
        return distributed.Client(scheduler, timeout="20s"), True
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(
            f"cannot reach the Dask scheduler at {scheduler} ({type(exc).__name__}: {exc})"
        ) from None


def _run_dask(
    tasks: Sequence[CohortTask],
    job: CohortJob,
    scheduler: str | Client,
    on_done: Callable[[SessionOutcome], None],
) -> str:
    """Run the sessions as Dask tasks; returns the scheduler's address."""
    client, owned = _dask_client(scheduler)
    address = str(getattr(client.scheduler, "address", None) or scheduler)
    futures: dict[Any, CohortTask] = {}
    finished = False
    try:
        token = secrets.token_hex(4)
        for t in tasks:
            fut = client.submit(
                process_session,
                t,
                job,
                key=f"spinefuse-cohort-{session_dirname(t.session_id)}-{token}",
                pure=False,
            )
            futures[fut] = t
        for fut in _distributed().as_completed(list(futures)):
            task = futures[fut]
            try:
                outcome = fut.result()
            except Exception as exc:  # the worker died (KilledWorker) or was lost: infrastructure, not data
                outcome = SessionOutcome(
                    task,
                    "failed",
                    error=naming_file(
                        f"not analysed: the Dask worker running it failed ({type(exc).__name__}: {exc})",
                        task.path,
                    ),
                )
            on_done(outcome)
        finished = True
    finally:
        if not finished and futures:
            client.cancel(list(futures))
        if owned:
            client.close()
    return address


# --- the run -------------------------------------------------------------------------------------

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
    progress: SessionProgress | None = None,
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
    _remember_bundle(bundle, models_sha, bundle_root)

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
            executor = f"dask ({_run_dask(tasks, job, scheduler, on_done)})"
        elif workers > 1:
            executor = f"local process pool ({min(workers, len(tasks))} workers)"
            _run_pool(tasks, job, workers, on_done)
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

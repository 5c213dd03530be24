"""The executors of a cohort run beside the serial one: a local pool of warm 'spawn' worker processes
(each loads the bundle and makes the frame CNN's runner once, in its initializer) and a Dask cluster (each
worker loads the bundle on its first session). A worker that dies fails its session, not the run."""

from __future__ import annotations

import importlib
import secrets
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import suppress
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError, SpinefuseError
from ..models.scoring import reuse_runners
from .cache import session_dirname
from .records import CohortJob, CohortTask, SessionOutcome
from .worker import naming_file, process_session, worker_bundle

if TYPE_CHECKING:
    from distributed import Client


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
    (when torch is loaded: see `models.runners.torch_threads`; scoring sets its own) and numpy's BLAS
    threads, the bundle loaded once, and the frame CNN's runner made once (`models.scoring.reuse_runners`)."""
    reuse_runners()
    if threads is not None:
        _limit_blas(threads)
    if threads is not None and "torch" in sys.modules:
        import torch

        torch.set_num_threads(threads)
    with suppress(SpinefuseError):  # each session will report it
        worker_bundle(bundle_dir, expected_sha256)


def run_pool(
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


def run_dask(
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

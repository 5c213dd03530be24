"""One session of a cohort run, the same on every executor: `process_session` reuses the cached result for
its key or analyses the recording with the run's bundle (loaded once per process) and writes its folder
atomically; a broken session is recorded as failed, never raised."""

from __future__ import annotations

import os
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..analyze import analyze_session
from ..errors import ConfigError, DocumentError, SpinefuseError
from ..fsutil import json_text, read_json, write_new_file
from ..fusion.bundle import ModelBundle, load_bundle, models_sha256
from ..io.fingerprint import input_sha256
from ..models.runners import torch_threads
from ..report import FIGURE_MODULES, json_ready, write_report
from ..results import Analysis
from .cache import (
    RESULT_FILE,
    CacheKey,
    commit,
    discard,
    fresh_partial,
    is_complete,
    session_dir,
    write_key,
)
from .records import CohortJob, CohortTask, SessionOutcome, Status

RESULT_KIND = "spinefuse-cohort-session"
RECORDING_FIELDS = ("session_id", "subject_id", "dataset", "bmi", "force_setpoint_n", "speed_mm_s")
"""Metadata of the recording kept in result.json: they complete what the manifest leaves out."""


_BUNDLES: dict[tuple[str, str], ModelBundle] = {}
_BUNDLES_LOCK = threading.Lock()
_LOADS = [0]
"""Bundles this process has loaded from disk (`worker_bundle` or handed over by `remember_bundle`)."""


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


def remember_bundle(bundle: ModelBundle, sha: str, bundle_dir: Path) -> None:
    """Hand this process's `worker_bundle` the bundle the run loaded (models hash `sha`) from `bundle_dir`."""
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

"""Cohort runs: `analyze` over every session of a cohort manifest, cached and resumable, on this machine
(serial or a process pool) or a Dask cluster, and the cohort's tables.

- `run_cohort(manifest, bundle_dir, out_dir, ...)` → `CohortRun` (see `run`); results under
  ``OUT/sessions/<session>/`` keyed by input, configuration and model hashes (see `cache`), the run's
  summary in ``OUT/run.json``;
- `write_cohort_report(out_dir)` → `CohortReport`: tables per subject, BMI group, set point, speed and
  split, as CSV, Markdown and self-contained HTML under ``OUT/report/`` (numbers in `aggregate`, tables
  and files in `render`).
"""

from __future__ import annotations

from .aggregate import GROUPINGS, CohortResults, CohortSession, GroupRow, group_rows, load_results
from .cache import CacheKey, config_sha256, is_complete, session_dir
from .records import CohortJob, CohortRun, CohortTask, SessionOutcome
from .render import REPORT_DIR, CohortReport, CohortReportFiles, write_cohort_report
from .run import SUMMARY_FILE, run_cohort
from .worker import process_session

__all__ = [
    "GROUPINGS",
    "REPORT_DIR",
    "SUMMARY_FILE",
    "CacheKey",
    "CohortJob",
    "CohortReport",
    "CohortReportFiles",
    "CohortResults",
    "CohortRun",
    "CohortSession",
    "CohortTask",
    "GroupRow",
    "SessionOutcome",
    "config_sha256",
    "group_rows",
    "is_complete",
    "load_results",
    "process_session",
    "run_cohort",
    "session_dir",
    "write_cohort_report",
]

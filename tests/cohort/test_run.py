"""`run_cohort`: broken sessions are isolated, killed runs resume, every executor gives the same results."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import spinefuse.cohort.worker as worker_module
from spinefuse.analyze import AnalyzeOptions
from spinefuse.cohort import load_results, run_cohort, session_dir
from spinefuse.cohort.run import select_tasks
from spinefuse.errors import ConfigError
from spinefuse.io.manifest import read_manifest


def _result(out: Path, session_id: str) -> dict[str, object]:
    return json.loads((session_dir(out, session_id) / "result.json").read_text())


def _key(out: Path, session_id: str) -> str:
    return str(json.loads((session_dir(out, session_id) / "key.json").read_text())["key"])


def _copy_cohort(manifest: Path, tmp_path: Path) -> Path:
    shutil.copytree(manifest.parent, tmp_path / "cohort")
    return tmp_path / "cohort" / manifest.name


def _hidden(out: Path) -> list[str]:
    return sorted(p.name for p in (out / "sessions").iterdir() if p.name.startswith("."))


def test_a_corrupt_session_is_reported_and_the_others_complete(
    cohort_manifest: Path, tiny_bundle: Path, options: AnalyzeOptions, tmp_path: Path
) -> None:
    manifest = _copy_cohort(cohort_manifest, tmp_path)
    sessions = read_manifest(manifest).sessions
    broken = sessions[1]
    broken.path.write_bytes(b"\x89MCAP0\r\n" + b"not an mcap file " * 64)
    out = tmp_path / "out"
    run = run_cohort(manifest, tiny_bundle, out, options=options, threads=1)
    assert [o.status for o in run.outcomes] == ["computed", "failed", "computed"]
    failure = run.outcomes[1]
    assert failure.session_id == broken.session_id
    assert failure.error is not None and str(broken.path) in failure.error
    assert "internal error" not in failure.error  # the reader's own error, not a crash
    assert run.ok and run.counts == {"computed": 2, "cached": 0, "failed": 1}
    assert not session_dir(out, broken.session_id).exists() and _hidden(out) == []
    summary = json.loads(run.summary.read_text())
    assert summary["counts"] == run.counts
    assert summary["sessions"][1]["status"] == "failed" and summary["sessions"][1]["error"] == failure.error
    results = load_results(out)
    assert [s.session_id for s in results.failures] == [broken.session_id]
    assert len(results.completed) == 2


def test_a_missing_recording_is_a_failure_not_a_crash(
    workspace, tiny_bundle: Path, options: AnalyzeOptions
) -> None:
    gone = read_manifest(workspace.manifest).sessions[0]
    gone.path.unlink()
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, threads=1)
    assert [o.status for o in run.outcomes] == ["failed", "cached", "cached"]
    assert str(gone.path) in (run.outcomes[0].error or "")


def test_a_crash_mid_session_leaves_no_result_and_the_next_run_resumes(
    workspace, tiny_bundle: Path, options: AnalyzeOptions, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The first two sessions are done (cached); the third one crashes while its report is written."""
    last = workspace.run.outcomes[2].session_id
    shutil.rmtree(session_dir(workspace.out, last))
    real = worker_module.write_report

    def half_then(exc: BaseException) -> object:
        def write(analysis: object, out_dir: Path) -> object:
            (Path(out_dir) / "report.json").write_text("{")  # half a result in the temporary folder
            raise exc

        return write

    monkeypatch.setattr(worker_module, "write_report", half_then(RuntimeError("disk on fire")))
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, threads=1)
    assert [o.status for o in run.outcomes] == ["cached", "cached", "failed"]
    assert "internal error (RuntimeError: disk on fire)" in (run.outcomes[2].error or "")
    assert not session_dir(workspace.out, last).exists() and _hidden(workspace.out) == []

    monkeypatch.setattr(worker_module, "write_report", half_then(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, threads=1)
    assert not session_dir(workspace.out, last).exists() and _hidden(workspace.out) == []

    monkeypatch.setattr(worker_module, "write_report", real)
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, threads=1)
    assert [o.status for o in run.outcomes] == ["cached", "cached", "computed"]
    assert _result(workspace.out, last) == _result(workspace.run.out_dir, last)


KILLED_CHILD = r"""
import os, signal, sys
import spinefuse.cohort.worker as worker_module
from spinefuse.analyze import AnalyzeOptions
from spinefuse.cohort.run import run_cohort
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.signals.quality import SignalCheckConfig

real = worker_module.write_report

def write_then_die(analysis, out_dir):
    real(analysis, out_dir)
    os.kill(os.getpid(), signal.SIGKILL)  # killed after the report files, before key.json and the rename

worker_module.write_report = write_then_die
run_cohort(sys.argv[1], sys.argv[2], sys.argv[3], threads=1,
           options=AnalyzeOptions(scoring=ScoringConfig(threads=1), reliance=False,
                                  signal_check=SignalCheckConfig.preset("off")))
"""  # the same options as the reference run (conftest.OPTIONS), so its finished sessions are cached


def test_a_killed_process_leaves_only_a_hidden_partial_that_the_next_run_replaces(
    workspace, tiny_bundle: Path, options: AnalyzeOptions
) -> None:
    last = workspace.run.outcomes[2].session_id
    shutil.rmtree(session_dir(workspace.out, last))
    child = subprocess.run(
        [sys.executable, "-c", KILLED_CHILD, str(workspace.manifest), str(tiny_bundle), str(workspace.out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert child.returncode == -signal.SIGKILL, child.stderr
    assert not session_dir(workspace.out, last).exists()
    (leftover,) = _hidden(workspace.out)
    assert leftover.endswith(".partial") and last in leftover
    assert not (workspace.out / "sessions" / leftover / "key.json").exists()
    tables = load_results(workspace.out)  # the tables read key-complete folders only, never the partial
    assert [s.session_id for s in tables.completed] == [o.session_id for o in workspace.run.outcomes[:2]]
    assert [s.session_id for s in tables.failures] == [last]
    assert "result missing" in (tables.failures[0].error or "")

    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, threads=1)
    assert [o.status for o in run.outcomes] == ["cached", "cached", "computed"]
    assert _hidden(workspace.out) == []
    assert _result(workspace.out, last) == _result(workspace.run.out_dir, last)


def test_dask_gives_the_same_results_as_the_local_run(
    reference, tiny_bundle: Path, options: AnalyzeOptions, tmp_path: Path
) -> None:
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "out"
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        run = run_cohort(
            reference.manifest,
            tiny_bundle,
            out,
            options=options,
            scheduler=cluster.scheduler_address,
            threads=1,
        )
    assert run.executor.startswith("dask") and run.counts["computed"] == 3
    for mine, theirs in zip(run.outcomes, reference.run.outcomes, strict=True):
        assert mine.session_id == theirs.session_id and mine.key == theirs.key
        a, b = _result(out, mine.session_id), _result(reference.out, theirs.session_id)
        assert a["methods"] == b["methods"]  # per-method scores and levels
        assert a == b
    again = run_cohort(reference.manifest, tiny_bundle, out, options=options)  # the cache is shared
    assert again.counts["cached"] == 3


def test_a_local_pool_gives_the_same_results(workspace, tiny_bundle: Path, options: AnalyzeOptions) -> None:
    redo = workspace.run.outcomes[1].session_id
    shutil.rmtree(session_dir(workspace.out, redo))
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, workers=2, threads=1)
    assert run.executor == "local process pool (2 workers)"
    assert [o.status for o in run.outcomes] == ["cached", "computed", "cached"]
    assert _result(workspace.out, redo) == _result(workspace.run.out_dir, redo)
    assert _key(workspace.out, redo) == workspace.run.outcomes[1].key


def test_warm_pool_workers_load_the_bundle_once_for_many_sessions(
    workspace, tiny_bundle: Path, options: AnalyzeOptions
) -> None:
    """Three sessions on two warm workers: each session names its worker process, which had loaded the
    bundle exactly once (in its initializer), and one worker ran at least two sessions; results equal the
    serial run's."""
    shutil.rmtree(workspace.out)
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, workers=2, threads=1)
    assert run.counts["computed"] == 3, [o.error for o in run.outcomes]
    workers = [o.worker for o in run.outcomes]
    assert all(w is not None and w[1] == 1 for w in workers), workers
    pids = [w[0] for w in workers if w is not None]
    assert os.getpid() not in pids and len(set(pids)) <= 2 and len(set(pids)) < len(pids)
    assert run.sessions_per_min == pytest.approx(60.0 * 3 / run.wall_s)
    for o in run.outcomes:
        assert _result(workspace.out, o.session_id) == _result(workspace.run.out_dir, o.session_id)


def test_each_session_records_its_split_and_a_split_selects_its_subjects(
    workspace, tiny_bundle: Path, options: AnalyzeOptions
) -> None:
    manifest = read_manifest(workspace.manifest)
    split_of = {s: name for name, members in manifest.splits.items() for s in members}
    assert [o.task.split for o in workspace.run.outcomes] == [
        split_of[o.task.subject_id] for o in workspace.run.outcomes
    ]
    test_subjects = manifest.splits["d2-test"]
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, split="d2-test")
    assert [o.task.subject_id for o in run.outcomes] == test_subjects
    summary = json.loads(run.summary.read_text())
    assert summary["selection"] == {"dataset": None, "split": "d2-test"}
    assert [s["split"] for s in summary["sessions"]] == ["d2-test"] * len(test_subjects)
    assert len(select_tasks(manifest, dataset=2)) == 3 and select_tasks(manifest, dataset="2")


def test_bad_selections_and_executors_are_config_errors(
    cohort_manifest: Path, tiny_bundle: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match="no split named 'nope'"):
        run_cohort(cohort_manifest, tiny_bundle, out, split="nope")
    with pytest.raises(ConfigError, match="no session to analyse"):
        run_cohort(cohort_manifest, tiny_bundle, out, dataset=7)
    with pytest.raises(ConfigError, match="not both"):
        run_cohort(cohort_manifest, tiny_bundle, out, workers=2, scheduler="tcp://localhost:8786")
    with pytest.raises(ConfigError, match="at least 1"):
        run_cohort(cohort_manifest, tiny_bundle, out, workers=0)
    assert not out.exists()


def test_a_second_run_into_the_same_folder_at_once_is_refused(
    cohort_manifest: Path, tiny_bundle: Path, tmp_path: Path
) -> None:
    fcntl = pytest.importorskip("fcntl")
    out = tmp_path / "out"
    out.mkdir()
    with (out / ".run.lock").open("a") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX)
        with pytest.raises(ConfigError, match="another cohort run"):
            run_cohort(cohort_manifest, tiny_bundle, out)
    assert not (out / "run.json").exists()


NO_TORCH_CHILD = r"""
import json, sys
from pathlib import Path
from spinefuse.analyze import AnalyzeOptions
from spinefuse.cohort.run import run_cohort
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.signals.quality import SignalCheckConfig
options = AnalyzeOptions(
    scoring=ScoringConfig(threads=1, backend="onnxruntime"), signal_check=SignalCheckConfig.preset("off")
)
run = run_cohort(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]), options=options, threads=1)
print(json.dumps({"statuses": [o.status for o in run.outcomes], "torch": "torch" in sys.modules}))
"""


def test_a_cohort_on_onnx_runtime_from_a_cached_export_never_imports_torch(
    cohort_manifest: Path, tiny_bundle: Path, tmp_path: Path
) -> None:
    from spinefuse.fusion.bundle import load_bundle
    from spinefuse.models.backends import available, export_onnx

    if not available("onnxruntime"):
        pytest.skip("onnxruntime is not installed")
    model = load_bundle(tiny_bundle).frame_model
    assert model is not None
    cache = tmp_path / "cache"
    export_onnx(model, model.preprocessing.input_size, cache)
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-c", NO_TORCH_CHILD, str(cohort_manifest), str(tiny_bundle), str(out)],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
        env=os.environ | {"SPINEFUSE_EXPORT_CACHE": str(cache)},
    )
    doc = json.loads(done.stdout.strip().splitlines()[-1])
    assert doc["statuses"] == ["computed"] * 3
    assert doc["torch"] is False  # threads=1 asked for torch threads: not a reason to load it
    for session in read_manifest(cohort_manifest).sessions:
        report = json.loads((session_dir(out, session.session_id) / "report.json").read_text())
        scoring = report["signals"]["us"]["config"]["scoring"]
        assert scoring["backend"] == "onnxruntime" and not scoring["backend_note"]

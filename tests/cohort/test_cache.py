"""The result cache: a rerun reuses what is still valid and redoes exactly what changed."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

from spinefuse.analyze import AnalyzeOptions
from spinefuse.cohort import run_cohort
from spinefuse.cohort.cache import (
    CacheKey,
    config_sha256,
    is_complete,
    session_dir,
    session_dirname,
)
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io.fingerprint import input_sha256
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.signals.settings import SignalSettings


def _mtimes(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in (out / "sessions").rglob("*")}


def _keys(out: Path) -> dict[str, str]:
    return {p.parent.name: json.loads(p.read_text())["key"] for p in (out / "sessions").glob("*/key.json")}


def test_a_second_run_computes_nothing_and_leaves_the_results_untouched(
    workspace, tiny_bundle: Path, options: AnalyzeOptions
) -> None:
    before = _mtimes(workspace.out)
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, threads=1)
    assert run.counts == {"computed": 0, "cached": 3, "failed": 0}
    assert [o.key for o in run.outcomes] == [o.key for o in workspace.run.outcomes]
    assert _mtimes(workspace.out) == before  # not one file rewritten, added or removed
    summary = json.loads(run.summary.read_text())
    assert [s["status"] for s in summary["sessions"]] == ["cached"] * 3


def test_a_changed_configuration_reruns_every_session(
    workspace, tiny_bundle: Path, options: AnalyzeOptions
) -> None:
    before = _keys(workspace.out)
    strided = replace(options, scoring=replace(options.scoring, stride=2))
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=strided, threads=1)
    assert run.counts == {"computed": 3, "cached": 0, "failed": 0}
    after = _keys(workspace.out)
    assert set(after) == set(before) and all(after[k] != before[k] for k in before)
    settings = load_bundle(tiny_bundle).settings
    for o in run.outcomes:
        key = json.loads((session_dir(workspace.out, o.session_id) / "key.json").read_text())
        assert key["config_sha256"] == config_sha256(strided, settings)
    again = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=strided, threads=1)
    assert again.counts["cached"] == 3


def test_a_changed_recording_reruns_only_that_session(
    workspace, tiny_bundle: Path, options: AnalyzeOptions
) -> None:
    first, second, third = (o.session_id for o in workspace.run.outcomes)
    paths = [o.path for o in workspace.run.outcomes]
    mine = [workspace.manifest.parent / p.relative_to(workspace.run.manifest.parent) for p in paths]
    shutil.copyfile(mine[0], mine[1])  # the second session's file now holds another (valid) recording
    before = _mtimes(workspace.out)
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, threads=1)
    assert {o.session_id: o.status for o in run.outcomes} == {
        first: "cached",
        second: "computed",
        third: "cached",
    }
    key = json.loads((session_dir(workspace.out, second) / "key.json").read_text())
    assert key["input_sha256"] == input_sha256(mine[1])
    after = _mtimes(workspace.out)
    for name, mtime in before.items():
        if not name.startswith(f"sessions/{session_dirname(second)}"):
            assert after[name] == mtime, name


def test_an_incomplete_result_is_computed_again(
    workspace, tiny_bundle: Path, options: AnalyzeOptions
) -> None:
    target = workspace.run.outcomes[2].session_id
    (session_dir(workspace.out, target) / "levels.png").unlink()
    run = run_cohort(workspace.manifest, tiny_bundle, workspace.out, options=options, threads=1)
    assert [o.status for o in run.outcomes] == ["cached", "cached", "computed"]
    assert (session_dir(workspace.out, target) / "levels.png").is_file()


def test_the_key_depends_on_input_config_and_models_but_not_threads() -> None:
    settings = SignalSettings()
    one, four = (AnalyzeOptions(scoring=ScoringConfig(threads=n)) for n in (1, 4))
    assert config_sha256(one, settings) == config_sha256(four, settings)
    assert config_sha256(one, settings) != config_sha256(AnalyzeOptions(ScoringConfig(stride=2)), settings)
    assert config_sha256(one, settings) != config_sha256(AnalyzeOptions(reliance=False), settings)
    assert config_sha256(one, settings) != config_sha256(one, replace(settings, step_mm=2.0))
    key = CacheKey("a", "b", "c")
    assert (
        len({key.digest, replace(key, input_sha256="x").digest, replace(key, models_sha256="x").digest}) == 3
    )


def test_a_key_file_alone_is_not_a_result(tmp_path: Path) -> None:
    key = CacheKey("a", "b", "c")
    (tmp_path / "key.json").write_text(json.dumps(key.to_dict() | {"files": {"report.json": 10}}))
    assert not is_complete(tmp_path, key)
    (tmp_path / "report.json").write_text("0123456789")
    assert is_complete(tmp_path, key)
    assert not is_complete(tmp_path, replace(key, config_sha256="other"))


def test_session_folders_are_safe_and_distinct() -> None:
    assert session_dirname("D2-S01-scan-10N-20mms") == "D2-S01-scan-10N-20mms"
    odd = [session_dirname(s) for s in ("a/b", "a_b", "a b", "../x", ".hidden")]
    assert len(set(odd)) == len(odd)
    assert all("/" not in n and not n.startswith(".") for n in odd)

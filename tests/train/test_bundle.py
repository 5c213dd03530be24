"""`train bundle`: labelled sessions of a manifest → a bundle that analyses; too few subjects; resuming."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from spinefuse.analyze import analyze_session
from spinefuse.errors import ConfigError
from spinefuse.fusion.bundle import load_bundle
from spinefuse.fusion.ranges import ranges_of_sessions
from spinefuse.io.manifest import read_manifest
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse.train.bundle import BundleTrainConfig, split_subjects, train_bundle
from spinefuse.train.cnn import CNNTrainConfig
from spinefuse_cli.main import app

TINY = BundleTrainConfig(
    cnn=CNNTrainConfig.preset("quick", mode="random", epochs=1, input_size=(32, 32), max_frames_per_class=40),
    folds=2,
    fusion_epochs=2,
    seed=1,
)


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four simulated subjects, one labelled scan each (the simulator writes the labels)."""
    spec = CohortSpec(datasets=(2,), subjects={2: 4}, setpoints_n=(15.0,), speeds_mm_s=(20.0,))
    return simulate_cohort(tmp_path_factory.mktemp("cohort"), spec=spec, seed=2, frame_size=(48, 36))


def _unlabelled_copy(manifest: Path, tmp_path: Path, keep: int) -> Path:
    """The manifest with only `keep` subjects' sessions still labelled (the others stripped of labels)."""
    from spinefuse.io import open_session
    from spinefuse.io.writer import SessionWriter

    doc = json.loads(manifest.read_text())
    subjects = sorted({s["subject_id"] for s in doc["sessions"]})
    for entry in doc["sessions"]:
        source = manifest.parent / entry["path"]
        if entry["subject_id"] in subjects[:keep]:
            entry["path"] = str(source.resolve())
            continue
        session = open_session(source)
        target = tmp_path / f"{entry['session_id']}.mcap"
        with SessionWriter(target, metadata=session.metadata) as writer:
            writer.write_pose(session.pose.t_ns, session.pose.position_m, session.pose.orientation_xyzw)
        entry["path"] = str(target)
    out = tmp_path / "partial.manifest.json"
    out.write_text(json.dumps(doc))
    return out


def test_split_is_by_subject_and_uses_the_manifests_splits(cohort: Path) -> None:
    manifest = read_manifest(cohort)
    subjects = manifest.subjects()
    split = split_subjects(manifest, subjects, seed=0)
    assert sorted(s for part in split.values() for s in part) == subjects
    assert all(split.values())
    assert len(split["test"]) == len(split["val"]) == 1 and len(split["train"]) == 2
    assert split == split_subjects(manifest, subjects, seed=0)


def test_too_few_labelled_subjects_says_how_many(cohort: Path, tmp_path: Path) -> None:
    partial = _unlabelled_copy(cohort, tmp_path, keep=2)
    with pytest.raises(ConfigError) as info:
        train_bundle(partial, tmp_path / "bundle", TINY)
    text = str(info.value)
    assert "2 labelled subject(s)" in text and "needs at least 3" in text and "no level labels" in text
    assert not (tmp_path / "bundle").exists() and not (tmp_path / ".bundle.building").exists()


def test_refuses_an_out_folder_that_is_not_a_bundle(cohort: Path, tmp_path: Path) -> None:
    out = tmp_path / "important"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    result = CliRunner().invoke(app, ["train", "bundle", str(cohort), "--out", str(out)])
    assert result.exit_code == 1 and "not a spinefuse model bundle" in result.output
    assert (out / "notes.txt").read_text() == "keep me" and len(list(out.iterdir())) == 1


def test_bundle_trains_analyses_and_resumes(cohort: Path, tmp_path: Path) -> None:
    out = tmp_path / "lab-models"
    seen: list[str] = []

    class StopTrainingError(Exception):
        pass

    def interrupting(stage: str, done: int, total: int) -> None:
        seen.append(stage)
        if stage.startswith("US localiser"):  # the last of TRUSTED_FIRST
            raise StopTrainingError

    with pytest.raises(StopTrainingError):
        train_bundle(cohort, out, TINY, progress=interrupting)
    work = tmp_path / ".lab-models.building"
    stages = json.loads((work / "stages.json").read_text())["stages"]
    assert {"cv", "frame_cnn", "fusion", "force"} <= set(stages) and "us" not in stages
    assert not out.exists()

    rerun: list[str] = []
    path = train_bundle(cohort, out, TINY, progress=lambda s, d, t: rerun.append(s))
    assert not any(s.startswith(("frame CNN", "Force localiser", "Fusion localiser")) for s in rerun)
    assert any(s.startswith("US localiser") for s in rerun)
    assert not work.exists()

    doc = json.loads(path.read_text())
    trained = doc["trained_on"]
    assert doc["created_by"] == "spinefuse train bundle" and trained["simulated"] is True
    split = trained["subjects"]
    assert sorted(s for part in split.values() for s in part) == read_manifest(cohort).subjects()
    assert not set(split["test"]) & (set(split["train"]) | set(split["val"]))
    cv = trained["frame_cnn_cv"]
    assert len(cv["folds"]) == 2 and 0.0 <= cv["mean_accuracy"] <= 1.0
    assert sorted(s for f in cv["folds"] for s in f["subjects"]) == sorted(split["train"] + split["val"])
    held = trained["held_out"]["localisers"]
    n_test_levels = held["fusion"]["levels"]
    assert n_test_levels >= 4 and all(held[v]["levels"] == n_test_levels for v in ("force", "us"))
    for v in ("fusion", "force", "us"):  # decoded and raw argmax, and calibration on the test subjects
        assert 0 <= held[v]["raw_correct_levels"] <= n_test_levels
        assert held[v]["calibration"]["temperature"] > 0 and held[v]["calibration"]["n_samples"] > 0
    force = trained["held_out"]["localisers"]["force"]
    assert {k: force[k] for k in stages["force"]} == stages["force"]  # the finished stage, not retrained
    assert "analyze" in trained["held_out"]["scored_by"]
    counts = [force[f"{k}_levels"] for k in ("correct", "abstained", "wrong", "missed")]
    assert sum(counts) == n_test_levels

    bundle = load_bundle(out)
    ranges = bundle.trained_ranges  # measured on the training subjects' recordings
    train_sessions = [s for s in read_manifest(cohort).sessions if s.subject_id in split["train"]]
    assert ranges is not None and ranges.n_sessions == len(train_sessions)
    assert ranges.vertebral_period_mm is not None and ranges.speed_mm_s is not None
    assert ranges == ranges_of_sessions(s.path for s in train_sessions)  # the recordings' own figures
    test_session = read_manifest(cohort).sessions
    entry = next(s for s in test_session if s.subject_id in split["test"])
    analysis = analyze_session(entry.path, bundle)
    # every method runs, or abstains because the signal it reads failed the vertebral-pattern check
    assert all(m.ran or m.abstained for m in analysis.methods.values())
    for variant in ("force", "us"):
        assert analysis.methods[variant].ran == analysis.signal_quality[variant].informative, variant
    agreed = analysis.signal_agreement is not None and analysis.signal_agreement.agrees
    either = any(q.informative for q in analysis.signal_quality.values())
    assert analysis.methods["fusion"].ran == (either or agreed)  # neither alone: read both if they agree
    assert analysis.methods["fusion"].on_agreement == (agreed and not either)

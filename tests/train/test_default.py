"""The default bundle recipe: what it writes, what it records, and that a failed build leaves no trace."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from spinefuse.fusion.bundle import check_bundle_target, load_bundle
from spinefuse.models.checkpoint import read_sidecar
from spinefuse.signals.settings import SignalSettings
from spinefuse.train import default as default_module
from spinefuse.train.cnn import CNNTrainConfig
from spinefuse.train.default import DefaultModelsConfig, train_default_models


def test_bundle_records_what_it_was_trained_on(tiny_bundle: Path) -> None:
    doc = json.loads((tiny_bundle / "bundle.json").read_text())
    trained = doc["trained_on"]
    assert trained["simulated"] is True and "SIMULATED" in trained["description"]
    subjects = trained["subjects"]
    assert sum(len(v) for v in subjects.values()) == 3
    assert not set(subjects["train"]) & set(subjects["test"])
    assert trained["families"] == ["paper"] and all(s.startswith("paper/") for s in subjects["train"])
    by_family = trained["held_out_by_family"]["paper"]["in_family_test"]
    assert by_family["fusion"]["levels"] == trained["held_out"]["localisers"]["fusion"]["levels"]
    # each subject is scanned at 10 and 15 N: 2 sessions a subject, 5 levels each
    for variant, held in trained["held_out"]["localisers"].items():
        assert held["levels"] == 5 * 2 * len(subjects["test"]), variant
        assert 0 <= held["correct_levels"] <= held["levels"]
        assert 0 <= held["raw_correct_levels"] <= held["levels"]
        assert held["calibration"]["temperature"] > 0 and held["calibration"]["n_samples"] > 0
    assert 0.0 <= trained["held_out"]["frame_cnn_accuracy"] <= 1.0
    assert set(doc["localisers"]) == {"fusion", "force", "us"}
    assert not (tiny_bundle / "cohort").exists() and not (tiny_bundle / "cnn").exists()
    for rel in doc["localisers"].values():
        side = read_sidecar(tiny_bundle / rel)
        assert SignalSettings.from_dict(side["signals"]) == SignalSettings()
        assert side["training"]["simulated"] is True
        assert side["durations"]["level_mm"]["n"] > 0 and side["calibration"]["temperature"] > 0
    bundle = load_bundle(tiny_bundle)
    assert bundle.frame_model is not None and bundle.trained_on_simulated is True
    assert bundle.settings.force.name == "spatial"
    ranges = bundle.trained_ranges  # measured on the training split's sessions
    assert ranges is not None and ranges.n_sessions == 2 * len(subjects["train"])
    assert ranges.speed_mm_s is not None and ranges.speed_mm_s[0] == pytest.approx(20.0, rel=0.03)
    assert ranges.frame_width_px == (48.0, 48.0) and ranges.frame_height_px == (36.0, 36.0)
    assert ranges.vertebral_period_mm is not None
    assert 30.0 <= ranges.vertebral_period_mm[0] <= ranges.vertebral_period_mm[1] <= 45.0


def test_a_failed_build_keeps_the_old_bundle(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "models"
    target.mkdir()
    old_doc = json.dumps({"kind": "spinefuse-model-bundle", "localisers": {}})
    (target / "bundle.json").write_text(old_doc)

    def broken(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("training interrupted")

    monkeypatch.setattr(default_module, "train_fusion", broken)
    config = DefaultModelsConfig(
        subjects=3,
        families=("paper",),
        held_out_families=(),
        frame_size=(40, 30),
        cnn=CNNTrainConfig.preset(
            "quick", mode="random", epochs=1, input_size=(32, 32), max_frames_per_class=20
        ),
        fusion_epochs=1,
    )
    with pytest.raises(RuntimeError, match="interrupted"):
        train_default_models(target, config)
    assert (target / "bundle.json").read_text() == old_doc
    assert sorted(p.name for p in tmp_path.iterdir()) == ["models"]


def test_too_few_subjects_and_unknown_families_are_refused(tmp_path: Path) -> None:
    from spinefuse.errors import ConfigError

    with pytest.raises(ConfigError, match="at least 3 subjects"):
        train_default_models(tmp_path / "m", DefaultModelsConfig(subjects=2))
    with pytest.raises(ConfigError, match=r"unknown randomisation families \['nowhere'\]"):
        train_default_models(tmp_path / "m", DefaultModelsConfig(held_out_families=("nowhere",)))
    with pytest.raises(ConfigError, match="cannot also be trained on"):
        train_default_models(tmp_path / "m", DefaultModelsConfig(held_out_families=("paper",)))
    assert not (tmp_path / "m").exists()


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_folder_that_is_not_a_bundle_is_refused_and_kept(tmp_path: Path) -> None:
    from spinefuse.errors import ConfigError

    target = tmp_path / "thesis"
    (target / "chapter").mkdir(parents=True)
    (target / "notes.txt").write_text("three years of work")
    (target / "chapter" / "1.tex").write_text("\\section{Intro}")
    before = _tree(tmp_path)
    with pytest.raises(ConfigError, match=r"is not a spinefuse model bundle.*nothing was changed"):
        train_default_models(target, DefaultModelsConfig(subjects=3))
    assert _tree(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(ConfigError, match="not a folder"):
        train_default_models(a_file, DefaultModelsConfig(subjects=3))
    assert a_file.read_text() == "x"


def test_a_bundle_with_foreign_files_is_refused_and_kept(tiny_bundle: Path, tmp_path: Path) -> None:
    import shutil

    from spinefuse.errors import ConfigError

    target = tmp_path / "models"
    shutil.copytree(tiny_bundle, target)
    (target / "my-results.csv").write_text("1,2,3")
    before = _tree(tmp_path)
    with pytest.raises(ConfigError, match=r"also holds my-results\.csv"):
        train_default_models(target, DefaultModelsConfig(subjects=3))
    assert _tree(tmp_path) == before
    (target / "my-results.csv").unlink()
    check_bundle_target(target)  # a bundle of only its own files may be replaced
    check_bundle_target(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    check_bundle_target(tmp_path / "empty")


def test_the_same_seed_trains_the_same_bundle(
    tiny_bundle: Path, tiny_recipe: DefaultModelsConfig, tmp_path: Path
) -> None:
    config = tiny_recipe
    first = json.loads((tiny_bundle / "bundle.json").read_text())["trained_on"]
    assert first["recipe"] == json.loads(json.dumps(config.to_dict(), default=str))
    again = json.loads(train_default_models(tmp_path / "again", config).read_text())["trained_on"]
    assert again["sessions"] == first["sessions"]
    for variant, held in first["held_out"]["localisers"].items():
        other = again["held_out"]["localisers"][variant]
        assert other["correct_levels"] == held["correct_levels"], variant
        assert other["distance_mean_mm"] == pytest.approx(held["distance_mean_mm"], abs=1e-6), variant
    assert again["held_out"]["frame_cnn_accuracy"] == pytest.approx(first["held_out"]["frame_cnn_accuracy"])


def test_no_folder_means_the_default_models_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from spinefuse.errors import ConfigError

    target = tmp_path / "models"
    target.mkdir()
    (target / "notes.txt").write_text("mine")
    monkeypatch.setenv("SPINEFUSE_MODELS", str(target))
    with pytest.raises(ConfigError, match=rf"{target.name}.*is not a spinefuse model bundle"):
        train_default_models(None, DefaultModelsConfig(subjects=3))
    assert [p.name for p in tmp_path.iterdir()] == ["models"] and (target / "notes.txt").read_text() == "mine"


def test_published_scores_are_what_analyze_gives(
    tiny_bundle: Path, tiny_recipe: DefaultModelsConfig, tmp_path: Path
) -> None:
    """bundle.json's held-out level scores, recomputed the way a user gets them: the recipe's test
    recordings simulated again and each run through `analyze_session` (defaults, signal check on) with the
    bundle loaded from disk."""
    from spinefuse.analyze import AnalyzeOptions, analyze_session
    from spinefuse.train.default import _entries, recipe_cohort

    held = json.loads((tiny_bundle / "bundle.json").read_text())["trained_on"]["held_out"]
    assert "analyze" in held["scored_by"] and "signal check on" in held["scored_by"]
    manifest = recipe_cohort(tiny_recipe, "paper", tiny_recipe.subjects, tmp_path / "paper")
    tests = _entries([manifest], ("test",))[0]["test"]
    assert [t.session_id for t in tests] == held_sessions(tiny_bundle)
    bundle = load_bundle(tiny_bundle)
    totals: dict[str, dict[str, int]] = {}
    distances: dict[str, list[float]] = {}
    for entry in tests:
        analysis = analyze_session(entry.path, bundle, AnalyzeOptions())
        for variant, method in analysis.methods.items():
            assert method.scores is not None or not method.ran
            t = totals.setdefault(variant, {"correct": 0, "abstained": 0, "levels": 0})
            if method.scores is not None:
                t["correct"] += method.scores.n_correct
                t["abstained"] += method.scores.n_abstained
                distances.setdefault(variant, []).extend(method.scores.distances_mm)
            t["levels"] += 5
    for variant, doc in held["localisers"].items():
        t = totals[variant]
        assert (doc["correct_levels"], doc["abstained_levels"], doc["levels"]) == (
            t["correct"],
            t["abstained"],
            t["levels"],
        ), variant
        mine = distances.get(variant, [])
        assert doc["distance_mean_mm"] == (pytest.approx(sum(mine) / len(mine)) if mine else None), variant
        assert (
            doc["correct_levels"] + doc["abstained_levels"] + doc["wrong_levels"] + doc["missed_levels"]
            == doc["levels"]
        )


def held_sessions(bundle_dir: Path) -> list[str]:
    return list(json.loads((bundle_dir / "bundle.json").read_text())["trained_on"]["sessions"]["test"])


def test_rescoring_refuses_a_bundle_the_default_recipe_did_not_make(
    tiny_bundle: Path, tmp_path: Path
) -> None:
    import shutil

    from spinefuse.errors import ConfigError
    from spinefuse.train.default import rescore_default_bundle

    target = tmp_path / "models"
    shutil.copytree(tiny_bundle, target)
    before = (target / "bundle.json").read_bytes()
    # the tiny recipe is not the default one: nothing is simulated, nothing rewritten
    with pytest.raises(ConfigError, match="not a bundle of the default recipe with its default settings"):
        rescore_default_bundle(target / "bundle.json")
    assert (target / "bundle.json").read_bytes() == before
    with pytest.raises(ConfigError, match=r"empty: no model bundle here \(no bundle.json\)"):
        rescore_default_bundle(tmp_path / "empty")

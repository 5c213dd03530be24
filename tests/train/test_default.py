"""The default bundle recipe: what it writes, what it records, and that a failed build leaves no trace."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from spinefuse.fusion.bundle import load_bundle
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
    assert bundle.settings.force.name == "authors-code"
    ranges = bundle.trained_ranges  # measured on the training split's sessions
    assert ranges is not None and ranges.n_sessions == 2 * len(subjects["train"])
    assert ranges.speed_mm_s is not None and ranges.speed_mm_s[0] == pytest.approx(20.0, rel=0.03)
    assert ranges.frame_width_px == (48.0, 48.0) and ranges.frame_height_px == (36.0, 36.0)
    assert ranges.vertebral_period_mm is not None
    assert 30.0 <= ranges.vertebral_period_mm[0] <= ranges.vertebral_period_mm[1] <= 45.0


def test_a_failed_build_keeps_the_old_bundle(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "models"
    target.mkdir()
    (target / "bundle.json").write_text("{}")

    def broken(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("training interrupted")

    monkeypatch.setattr(default_module, "train_fusion", broken)
    config = DefaultModelsConfig(
        subjects=3,
        frame_size=(40, 30),
        cnn=CNNTrainConfig.quick(mode="random", epochs=1, input_size=(32, 32), max_frames_per_class=20),
        fusion_epochs=1,
    )
    with pytest.raises(RuntimeError, match="interrupted"):
        train_default_models(target, config)
    assert (target / "bundle.json").read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["models"]


def test_too_few_subjects_is_refused(tmp_path: Path) -> None:
    from spinefuse.errors import ConfigError

    with pytest.raises(ConfigError, match="at least 3 subjects"):
        train_default_models(tmp_path / "m", DefaultModelsConfig(subjects=2))

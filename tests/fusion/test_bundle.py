"""Model bundles: written relative to their folder, loaded whole, refused when inconsistent."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from spinefuse.errors import ConfigError
from spinefuse.fusion.bundle import default_models_dir, load_bundle, write_bundle
from spinefuse.fusion.ranges import TrainedRanges
from spinefuse.models.checkpoint import save_checkpoint
from spinefuse.models.mstcn import MSTCN, MSTCNConfig
from spinefuse.signals.settings import SignalSettings


def _localiser(path: Path, settings: SignalSettings) -> Path:
    network = MSTCNConfig(in_channels=1, n_layers=2)
    return save_checkpoint(
        path,
        MSTCN(network),
        {
            "kind": "level-localiser",
            "variant": "force",
            "network": network.to_dict(),
            "signals": settings.to_dict(),
        },
    )


def test_round_trip_and_moving_the_folder(tmp_path: Path) -> None:
    settings = SignalSettings.preset("spatial", step_mm=0.5)
    root = tmp_path / "b"
    write_bundle(
        root,
        localisers={"force": _localiser(root / "force", settings)},
        settings=settings,
        trained_on={"simulated": False},
    )
    doc = json.loads((root / "bundle.json").read_text())
    assert doc["localisers"] == {"force": "force.safetensors"} and doc["frame_cnn"] is None
    moved = tmp_path / "elsewhere"
    shutil.move(root, moved)
    bundle = load_bundle(moved)
    assert bundle.settings == settings and bundle.frame_model is None
    assert set(bundle.localisers) == {"force"} and bundle.trained_on_simulated is False
    assert bundle.describe()["signals"]["step_mm"] == 0.5
    assert bundle.trained_ranges is None and "trained_ranges" not in doc  # written without: unknown


def test_trained_ranges_travel_in_bundle_json(tmp_path: Path) -> None:
    settings = SignalSettings()
    root = tmp_path / "b"
    ranges = TrainedRanges(vertebral_period_mm=(32.5, 41.0), speed_mm_s=(12.0, 20.0), n_sessions=6)
    write_bundle(
        root, localisers={"force": _localiser(root / "force", settings)}, settings=settings, ranges=ranges
    )
    doc = json.loads((root / "bundle.json").read_text())
    assert doc["trained_ranges"]["vertebral_period_mm"] == [32.5, 41.0]
    assert doc["trained_ranges"]["frame_width_px"] is None
    bundle = load_bundle(root)
    assert bundle.trained_ranges == ranges
    assert bundle.describe()["trained_ranges"]["speed_mm_s"] == [12.0, 20.0]


def test_inconsistent_bundles_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="spinefuse train default"):
        load_bundle(tmp_path / "nothing")
    root = tmp_path / "b"
    trained = _localiser(root / "force", SignalSettings.preset("paper"))
    write_bundle(root, localisers={"force": trained}, settings=SignalSettings.preset("spatial"))
    with pytest.raises(ConfigError, match="other signal settings"):
        load_bundle(root)
    with pytest.raises(ConfigError, match="inside its folder"):
        write_bundle(tmp_path / "c", localisers={"force": trained}, settings=SignalSettings())
    (root / "bundle.json").write_text('{"kind": "something else"}')
    with pytest.raises(ConfigError, match="not a spinefuse model bundle"):
        load_bundle(root)


def test_default_folder_follows_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("SPINEFUSE_MODELS", str(tmp_path / "mine"))
    assert default_models_dir() == tmp_path / "mine"
    monkeypatch.delenv("SPINEFUSE_MODELS")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert default_models_dir() == tmp_path / "cache" / "spinefuse" / "models"

"""Model bundles: written relative to their folder, loaded whole, refused when inconsistent, fingerprinted."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from spinefuse.errors import ConfigError, DocumentError
from spinefuse.fusion import bundle as bundle_module
from spinefuse.fusion.bundle import (
    SHIPPED_BUNDLE,
    TrainingRecord,
    bundle_files,
    copy_checkpoint,
    default_models_dir,
    find_bundle,
    load_bundle,
    models_document,
    models_sha256,
    read_bundle_document,
    read_trained_on,
    write_bundle,
)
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


def _bundle_at(root: Path) -> Path:
    settings = SignalSettings()
    write_bundle(root, localisers={"force": _localiser(root / "force", settings)}, settings=settings)
    return root


def test_the_search_order_for_a_bundle(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    shipped = _bundle_at(tmp_path / "shipped")
    monkeypatch.setattr(bundle_module, "SHIPPED_BUNDLE", shipped)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("SPINEFUSE_MODELS", str(tmp_path / "env"))
    # nothing at $SPINEFUSE_MODELS nor in the cache: the shipped bundle
    assert find_bundle() == (shipped, "shipped with spinefuse")
    cache = _bundle_at(tmp_path / "cache" / "spinefuse" / "models")
    assert find_bundle() == (cache, "user cache")
    env = _bundle_at(tmp_path / "env")
    assert find_bundle() == (env, "$SPINEFUSE_MODELS")
    assert find_bundle(tmp_path / "given") == (tmp_path / "given", "--models")  # given: nothing else tried
    loaded = bundle_module.load_default_bundle()
    assert loaded.root == env and loaded.source == "$SPINEFUSE_MODELS"
    assert loaded.describe()["source"] == "$SPINEFUSE_MODELS"
    monkeypatch.delenv("SPINEFUSE_MODELS")
    monkeypatch.setattr(bundle_module, "SHIPPED_BUNDLE", tmp_path / "none")
    shutil.rmtree(cache)
    with pytest.raises(ConfigError, match="no model bundle found"):
        find_bundle()


def test_bundle_files_names_only_what_the_bundle_holds(tmp_path: Path) -> None:
    root = _bundle_at(tmp_path / "b")
    assert bundle_files(root) == {"bundle.json", "force.safetensors", "force.json"}
    (root / "bundle.json").write_text("{}")
    assert bundle_files(root) is None
    assert bundle_files(tmp_path / "absent") is None


def test_the_shipped_bundle_is_small_complete_and_simulated() -> None:
    doc = json.loads((SHIPPED_BUNDLE / "bundle.json").read_text())
    files = [p for p in SHIPPED_BUNDLE.iterdir() if p.is_file()]
    assert {p.name for p in files} == bundle_files(SHIPPED_BUNDLE)  # nothing stray is shipped
    assert sum(p.stat().st_size for p in files) <= 10 * 1024 * 1024
    bundle = load_bundle(SHIPPED_BUNDLE)
    named = {v for v, rel in doc["localisers"].items() if rel}
    assert bundle.frame_model is not None and named == {"fusion", "force", "us"} == set(bundle.localisers)
    assert bundle.trained_on_simulated is True and doc["created_by"] == "spinefuse train default"
    held = doc["trained_on"]["held_out"]
    assert 0.5 < held["frame_cnn_accuracy"] <= 1.0
    assert set(held["localisers"]) == named
    for variant, scores in held["localisers"].items():
        assert 0 <= scores["correct_levels"] <= scores["levels"] and scores["levels"] > 0, variant
    grabber = doc["trained_on"]["held_out_by_family"]["grabber"]["test"]["localisers"]
    assert set(grabber) == named and all(s["levels"] > 0 for s in grabber.values())
    # the fusion design was chosen on validation, and every design and each input taken out was scored
    design = doc["fusion_design"]
    candidates = design["validation"]["candidates"]
    assert set(candidates) == {"early", "early-dropout", "late", "gated"}
    best = max(c["correct_levels"] for c in candidates.values())
    assert candidates[design["name"]]["correct_levels"] == best and bundle.design.name == design["name"]
    assert set(held["fusion_designs"]) == set(candidates) and held["fusion_design"] == design["name"]
    chosen = held["fusion_designs"][design["name"]]
    assert chosen["correct_levels"] == held["localisers"]["fusion"]["correct_levels"]  # the same fusion
    for removed, record in held["one_input_removed"].items():
        # with one input taken out, fusion is the remaining localiser, level for level
        assert record["levels_equal"] == record["levels_compared"] > 0, removed
        assert record["fusion"]["correct_levels"] == record["single"]["correct_levels"], removed
        assert record["abstained_where_single_right"] == 0, removed


def test_read_trained_on_gives_the_record_or_says_what_is_wrong(tmp_path: Path) -> None:
    shipped = read_trained_on(SHIPPED_BUNDLE / "bundle.json")
    doc = json.loads((SHIPPED_BUNDLE / "bundle.json").read_text())
    assert shipped == doc["trained_on"] and shipped["simulated"] is True
    assert set(shipped["held_out"]["localisers"]) == {"fusion", "force", "us"}
    with pytest.raises(DocumentError) as missing:
        read_trained_on(tmp_path / "bundle.json")
    assert missing.value.reason == "missing"
    untrained = {k: v for k, v in doc.items() if k != "trained_on"}
    (tmp_path / "bundle.json").write_text(json.dumps(untrained))
    with pytest.raises(DocumentError, match="must hold a 'trained_on' object") as corrupt:
        read_trained_on(tmp_path / "bundle.json")
    assert corrupt.value.reason == "corrupt"
    (tmp_path / "bundle.json").write_text("{not json")
    with pytest.raises(DocumentError, match="not a valid model bundle description"):
        read_trained_on(tmp_path / "bundle.json")
    (tmp_path / "bundle.json").write_text(json.dumps({**doc, "localisers": "all"}))
    with pytest.raises(DocumentError, match="localisers"):  # checked against the schema
        read_trained_on(tmp_path / "bundle.json")


def test_the_shipped_bundle_json_is_read_typed_and_given_back_unchanged() -> None:
    raw = json.loads((SHIPPED_BUNDLE / "bundle.json").read_text())
    doc = read_bundle_document(SHIPPED_BUNDLE)
    assert doc.to_dict() == raw and list(doc.to_dict()) == list(raw)
    assert doc.frame_cnn == raw["frame_cnn"] and dict(doc.localisers) == raw["localisers"]
    assert doc.trained_on is not None and doc.trained_on.simulated is True
    assert (
        doc.trained_on.recipe == raw["trained_on"]["recipe"] and doc.created_by == "spinefuse train default"
    )
    assert doc.ranges is not None and doc.ranges.n_sessions == raw["trained_ranges"]["n_sessions"]
    bundle = load_bundle(SHIPPED_BUNDLE)
    assert bundle.info == doc and bundle.trained_on_simulated is True
    assert bundle.describe()["trained_on"] == raw["trained_on"]


def test_write_bundle_writes_the_typed_document(tmp_path: Path) -> None:
    settings = SignalSettings()
    root = tmp_path / "b"
    force = _localiser(root / "force", settings)
    trained_on = {"simulated": False, "manifest": "m.json", "description": "two sessions"}
    path = write_bundle(
        root, localisers={"force": force}, settings=settings, trained_on=trained_on, created_by="test"
    )
    written = json.loads(path.read_text())
    assert list(written) == [
        "schema_version",
        "kind",
        "frame_cnn",
        "localisers",
        "signals",
        "trained_on",
        "created_by",
    ]
    assert written["trained_on"] == trained_on and written["localisers"] == {"force": "force.safetensors"}
    doc = read_bundle_document(path)
    assert doc.to_dict() == written and doc.trained_on == TrainingRecord.from_dict(trained_on)
    assert doc.trained_on is not None and doc.trained_on.simulated is False and doc.ranges is None
    assert load_bundle(root).trained_on_simulated is False


def test_a_bundle_json_against_its_schema_is_a_document_error_naming_it(tmp_path: Path) -> None:
    settings = SignalSettings()
    root = tmp_path / "b"
    path = write_bundle(root, localisers={"force": _localiser(root / "force", settings)}, settings=settings)
    good = json.loads(path.read_text())
    for edit, words in (
        (lambda d: d.pop("signals"), "'signals' is a required property"),
        (lambda d: d.update(localisers={"force": 3}), "localisers/force"),
        (lambda d: d.update(trained_on={"simulated": "yes"}), "trained_on/simulated"),
        (lambda d: d.update(typo=1), "'typo' was unexpected"),
        (lambda d: d.update(schema_version=2), "schema_version"),
    ):
        doc = json.loads(json.dumps(good))
        edit(doc)
        path.write_text(json.dumps(doc))
        with pytest.raises(DocumentError) as info:
            load_bundle(root)
        assert info.value.path == path and info.value.reason == "corrupt"
        assert str(info.value).startswith(f"{path}: not a valid model bundle description: ")
        assert words in str(info.value)
    # an invalid bundle.json of the bundle kind still marks its files as the bundle's (to be replaced whole)
    assert bundle_files(root) == {"bundle.json", "force.safetensors", "force.json"}
    path.write_text("[1, 2]")
    assert bundle_files(root) is None
    with pytest.raises(DocumentError, match="must hold a JSON object"):
        load_bundle(root)


SHIPPED_SHA256 = "c828f65214322fa0bea7a37f562d339865618f49d4746f6fc2093148b6067c81"
"""The shipped bundle's fingerprint, as the results files in examples/results/ name it."""


def test_the_fingerprint_follows_the_weights_not_the_folder() -> None:
    description = load_bundle(SHIPPED_BUNDLE).describe()
    assert models_sha256(description) == SHIPPED_SHA256
    moved = description | {"root": "/elsewhere", "source": "--models", "created_by": "someone"}
    assert models_sha256(moved) == SHIPPED_SHA256  # a copied bundle keeps its key
    doc = models_document(description)
    assert sorted(doc) == ["frame_cnn", "fusion_design", "localisers", "signals"]
    assert sorted(doc["localisers"]) == ["force", "fusion", "us"]
    assert doc["localisers"]["us"]["weights_sha256"] == description["localisers"]["us"]["weights_sha256"]
    assert (
        doc["fusion_design"]["weights_sha256"] == description["fusion_design"]["localiser"]["weights_sha256"]
    )
    assert "path" not in doc["frame_cnn"] and "root" not in doc
    changed = json.loads(json.dumps(description))
    changed["localisers"]["fusion"]["weights_sha256"] = "0" * 64
    assert models_sha256(changed) != SHIPPED_SHA256
    int8 = description | {
        "frame_cnn_int8": {"path": "x", "fp32_weights_sha256": "a", "calibration_sha256": "b"}
    }
    assert models_document(int8)["frame_cnn_int8"] == {"fp32_weights_sha256": "a", "calibration_sha256": "b"}
    assert models_sha256(int8) != SHIPPED_SHA256


def test_copy_checkpoint_brings_its_sidecar(tmp_path: Path) -> None:
    settings = SignalSettings()
    source = _localiser(tmp_path / "run" / "best", settings)
    target = copy_checkpoint(source, tmp_path / "b" / "force.safetensors")
    assert target == tmp_path / "b" / "force.safetensors"
    assert sorted(p.name for p in target.parent.iterdir()) == ["force.json", "force.safetensors"]
    assert target.read_bytes() == source.with_suffix(".safetensors").read_bytes()
    assert target.with_suffix(".json").read_bytes() == source.with_suffix(".json").read_bytes()
    write_bundle(target.parent, localisers={"force": target}, settings=settings)
    assert set(load_bundle(target.parent).localisers) == {"force"}

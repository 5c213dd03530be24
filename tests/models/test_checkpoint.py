"""Checkpoint sidecars: checked against data_schema on every read, typed, and given back as they were."""

from __future__ import annotations

import json
import shutil
from importlib import resources
from pathlib import Path

import jsonschema
import pytest

from spinefuse.errors import ConfigError, DocumentError
from spinefuse.fusion.bundle import SHIPPED_BUNDLE
from spinefuse.fusion.localiser import load_localiser
from spinefuse.models.checkpoint import (
    FrameSidecar,
    LocaliserSidecar,
    TrainingStateSidecar,
    load_state,
    read_sidecar,
    save_checkpoint,
    sidecar_of,
)
from spinefuse.models.frames import CLASSES, Preprocessing
from spinefuse.models.loading import load_frame_model
from spinefuse.models.mstcn import MSTCN, MSTCNConfig
from spinefuse.schema import validate_document


def test_the_new_schemas_are_valid_draft_2020_12() -> None:
    for name in ("checkpoint_sidecar.schema.json", "model_bundle.schema.json"):
        schema = json.loads(resources.files("spinefuse.data_schema").joinpath(name).read_text())
        jsonschema.Draft202012Validator.check_schema(schema)


@pytest.mark.parametrize("name", ["force", "us", "fusion"])
def test_shipped_localiser_sidecars_round_trip(name: str) -> None:
    doc = json.loads((SHIPPED_BUNDLE / f"{name}.json").read_text())
    side = LocaliserSidecar.from_dict(doc, SHIPPED_BUNDLE / f"{name}.json")
    assert side.to_dict() == doc
    assert side.variant == name and side.network["n_stages"] == 3 and side.network["n_maps"] == 32
    assert side.epoch == doc["metrics"]["epoch"] and side.trained_on_simulated is True
    assert side.calibration is not None and side.calibration.temperature == doc["calibration"]["temperature"]
    assert side.class_priors is not None and len(side.class_priors) == 7
    assert side.signals is not None and side.signals["force"]["name"] == "spatial"
    loc = load_localiser(SHIPPED_BUNDLE / f"{name}.safetensors")
    assert loc.sidecar == side and loc.temperature == side.calibration.temperature
    assert loc.weights_sha256 == doc["weights_sha256"]


def test_shipped_frame_cnn_sidecar_round_trips() -> None:
    doc = json.loads((SHIPPED_BUNDLE / "frame_cnn.json").read_text())
    side = FrameSidecar.from_dict(doc)
    assert side.to_dict() == doc
    assert side.architecture == "small_resnet" and side.kind == "frame-classifier"
    assert side.class_names == tuple(doc["classes"]) == CLASSES
    assert side.preprocessing.input_size == tuple(doc["preprocessing"]["input_size"])
    assert load_frame_model(SHIPPED_BUNDLE / "frame_cnn.safetensors").sidecar == side


def _copy(name: str, tmp_path: Path) -> Path:
    for suffix in (".safetensors", ".json"):
        shutil.copy(SHIPPED_BUNDLE / f"{name}{suffix}", tmp_path / f"{name}{suffix}")
    return tmp_path / f"{name}.safetensors"


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda d: d.pop("network"), ["'network' is a required property"]),
        (lambda d: d.pop("variant"), ["'variant' is a required property"]),
        (lambda d: d["calibration"].update(temperature=-1.0), ["calibration/temperature"]),
        (lambda d: d.update(weights_sha256="not-a-hash"), ["weights_sha256"]),
        (lambda d: d.update(kind="level-localizer"), ["kind"]),
    ],
)
def test_a_broken_localiser_sidecar_is_a_document_error_naming_it(
    tmp_path: Path, edit: object, words: list[str]
) -> None:
    weights = _copy("fusion", tmp_path)
    side = sidecar_of(weights)
    doc = json.loads(side.read_text())
    edit(doc)  # type: ignore[operator]
    side.write_text(json.dumps(doc))
    with pytest.raises(DocumentError) as info:
        read_sidecar(weights)
    assert info.value.path == side and info.value.reason == "corrupt"
    message = str(info.value)
    assert message.startswith(f"{side}: not a valid checkpoint sidecar")
    assert all(w in message for w in words), message
    with pytest.raises(DocumentError, match="not a valid checkpoint sidecar"):
        load_state(weights)


def test_an_unreadable_or_missing_sidecar_is_a_document_error(tmp_path: Path) -> None:
    weights = _copy("us", tmp_path)
    sidecar_of(weights).write_text("{ not json")
    with pytest.raises(DocumentError, match=r"us\.json: not a valid checkpoint sidecar \(") as info:
        load_localiser(weights)
    assert info.value.reason == "corrupt"
    sidecar_of(weights).unlink()
    with pytest.raises(DocumentError, match=r"us\.json: no checkpoint sidecar here") as missing:
        load_localiser(weights)
    assert missing.value.reason == "missing"


def test_frame_sidecars_without_kind_and_classes_are_frame_classifiers(tmp_path: Path) -> None:
    network = MSTCNConfig(in_channels=1, n_layers=1)
    doc = {"architecture": "resnet18", "preprocessing": Preprocessing(input_size=(8, 8)).to_dict()}
    path = save_checkpoint(tmp_path / "m", MSTCN(network), doc)
    written = read_sidecar(path)
    side = FrameSidecar.from_dict(written)
    assert side.kind is None and side.classes is None and side.class_names == CLASSES
    assert side.to_dict() == written and "classes" not in side.to_dict()
    assert side.weights_sha256 == written["weights_sha256"] and side.software == written["software"]
    bad = doc | {"preprocessing": {"input_size": [8], "mean": [0, 0, 0], "std": [1, 1, 1]}}
    with pytest.raises(DocumentError, match="preprocessing/input_size"):
        FrameSidecar.from_dict(bad, tmp_path / "bad.json")


def test_training_state_sidecars_are_typed() -> None:
    doc = {
        "kind": "training-state",
        "key": "abc",
        "data": "def",
        "epoch": 3,
        "history": [{"epoch": 1, "loss": 0.5, "val_accuracy": 0.6}],
        "best_epoch": 1,
        "val_accuracy": 0.6,
    }
    state = TrainingStateSidecar.from_dict(doc)
    assert (state.key, state.epoch, state.best_epoch, state.val_accuracy) == ("abc", 3, 1, 0.6)
    assert state.to_dict() == doc
    assert validate_document(doc | {"epoch": -1}, "sidecar") == ["epoch: -1 is less than the minimum of 0"]
    with pytest.raises(DocumentError, match=r"last\.json: not a valid checkpoint sidecar: .*'epoch'"):
        TrainingStateSidecar.from_dict({k: v for k, v in doc.items() if k != "epoch"}, "run/last.json")


def test_weights_load_as_numpy_without_torch_or_as_torch(tmp_path: Path) -> None:
    import numpy as np
    import torch

    weights = _copy("fusion", tmp_path)
    arrays, doc = load_state(weights, framework="numpy")
    tensors, same_doc = load_state(weights)
    assert doc == same_doc and arrays.keys() == tensors.keys() and len(arrays) == 120
    for name, array in arrays.items():
        assert isinstance(array, np.ndarray) and isinstance(tensors[name], torch.Tensor)
        assert array.dtype == np.float32 and np.array_equal(array, tensors[name].numpy())
    weights.write_bytes(weights.read_bytes()[:100])  # truncated: the hash check names it first
    with pytest.raises(ConfigError, match="do not match the hash"):
        load_state(weights, framework="numpy")

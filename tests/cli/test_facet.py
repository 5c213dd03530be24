"""`spinefuse facet` and `spinefuse train facet`: exit codes, one-line errors, JSON that parses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from spinefuse.models.checkpoint import save_checkpoint
from spinefuse.models.frames import Preprocessing, build_frame_model
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.session import SimulationConfig
from spinefuse.sim.sweep import SWEEP_PROTOCOL, simulate_sweep
from spinefuse_cli.main import app

runner = CliRunner()


def _checkpoint(path: Path, classes: list[str]) -> Path:
    import torch

    torch.manual_seed(0)
    model = build_frame_model("resnet18", num_classes=len(classes))
    sidecar = {
        "kind": "facet-classifier" if "facet" in classes else "frame-classifier",
        "architecture": "resnet18",
        "classes": classes,
        "preprocessing": Preprocessing(input_size=(32, 32)).to_dict(),
    }
    return save_checkpoint(path, model, sidecar)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "sweep-L3.mcap"
    subject = sample_subject(np.random.default_rng(5), "S05", bmi=24.0)
    config = SimulationConfig(protocol=SWEEP_PROTOCOL, frame_size=(48, 36))
    simulate_sweep(subject, "L3", out, config=config, seed=5)
    return out


def test_facet_json_parses_and_gives_both_planes(sweep: Path, tmp_path: Path) -> None:
    model = _checkpoint(tmp_path / "facet", ["non-facet", "facet"])
    result = runner.invoke(app, ["facet", str(sweep), "--model", str(model), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["simulated"] is True and doc["level"] == "L3" and doc["first_side"] == "right"
    right, left = doc["planes"]["right"], doc["planes"]["left"]
    assert right["position_mm"] < left["position_mm"]  # the sweep runs from the subject's right to left
    assert left["position_mm"] - right["position_mm"] >= doc["min_separation_mm"]
    assert len(right["base_position_m"]) == 3
    for plane in (right, left):  # labelled sweep: each side's error is |detected − labelled|
        assert plane["error_mm"] == pytest.approx(abs(plane["position_mm"] - plane["labelled_mm"]), abs=1e-9)
    assert set(doc["errors_mm"]) == {"right", "left"}
    assert len(doc["frames"]["probability"]) == len(doc["frames"]["t_ns"]) > 300  # every frame (stride 1)
    assert doc["model"]["positive_class"] == "facet"


def test_facet_table_for_people(sweep: Path, tmp_path: Path) -> None:
    model = _checkpoint(tmp_path / "facet", ["non-facet", "facet"])
    result = runner.invoke(app, ["facet", str(sweep), "--model", str(model), "--stride", "4"])
    assert result.exit_code == 0, result.output
    assert "SIMULATED" in result.stdout and "Facet planes" in result.stdout
    assert "right" in result.stdout and "left" in result.stdout


def test_a_missing_checkpoint_is_one_error_line(sweep: Path, tmp_path: Path) -> None:
    missing = tmp_path / "nope.safetensors"
    result = runner.invoke(app, ["facet", str(sweep), "--model", str(missing)])
    assert result.exit_code == 1
    assert result.stderr.strip() == f"Error: checkpoint {missing} not found"
    assert "Traceback" not in result.output


def test_a_vertebra_model_is_refused(sweep: Path, tmp_path: Path) -> None:
    model = _checkpoint(tmp_path / "cnn", ["gap", "vertebra"])
    result = runner.invoke(app, ["facet", str(sweep), "--model", str(model), "--json"])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "no 'facet' class" in lines[0]
    pickle = tmp_path / "model.pt"
    pickle.write_bytes(b"\x80\x04")
    refused = runner.invoke(app, ["facet", str(sweep), "--model", str(pickle)])
    assert refused.exit_code == 1 and "never unpickles" in refused.stderr


def test_a_missing_sweep_and_bad_options(tmp_path: Path) -> None:
    model = _checkpoint(tmp_path / "facet", ["non-facet", "facet"])
    missing = tmp_path / "none.mcap"
    result = runner.invoke(app, ["facet", str(missing), "--model", str(model)])
    assert result.exit_code == 1 and result.stderr.strip() == f"Error: {missing}: no such file or folder"
    side = runner.invoke(app, ["facet", str(missing), "--model", str(model), "--first-side", "up"])
    assert side.exit_code == 1 and "unknown first side 'up' (one of right, left)" in side.stderr


def test_train_facet_errors_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "m.json"
    bad.write_text("{not json")
    result = runner.invoke(app, ["train", "facet", str(bad), "--out", str(tmp_path / "out"), "--quick"])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"Error: {bad}: cannot read the manifest as JSON")
    no_splits = tmp_path / "n.json"
    no_splits.write_text(json.dumps({"schema_version": 1, "sessions": [], "splits": {}}))
    result = runner.invoke(app, ["train", "facet", str(no_splits), "--out", str(tmp_path / "o")])
    assert result.exit_code == 1 and "no split(s) train, val, test" in result.stderr
    zero = runner.invoke(
        app, ["train", "facet", str(no_splits), "--out", str(tmp_path / "o"), "--epochs", "0"]
    )
    assert zero.exit_code == 1 and zero.stderr.strip() == "Error: --epochs must be at least 1"

"""`spinefuse train cnn`: what reaches the study (the study itself is tested in tests/train)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

import spinefuse_cli.train as train_cli
from spinefuse.errors import ConfigError
from spinefuse_cli.main import app

runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "folds", "epochs"),
    [
        (["--quick"], 2, 3),
        (["--quick", "--folds", "5"], 5, 3),
        (["--quick", "--folds", "3", "--epochs", "1"], 3, 1),
        ([], 5, 30),
        (["--folds", "4"], 4, 30),
    ],
)
def test_train_cnn_passes_the_folds_asked_for(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], folds: int, epochs: int
) -> None:
    seen: dict[str, Any] = {}

    def study(manifest: Path, out: Path, **kwargs: Any) -> None:
        seen.update(kwargs)
        raise ConfigError("stopped before training")

    monkeypatch.setattr(train_cli, "run_cnn_study", study)
    result = runner.invoke(app, ["train", "cnn", str(tmp_path / "m.json"), "--out", str(tmp_path), *args])
    assert result.exit_code == 1 and "stopped before training" in result.output
    assert seen["folds"] == folds and seen["base"].epochs == epochs


def test_train_cnn_refuses_an_unknown_mode(tmp_path: Path) -> None:
    args = ["train", "cnn", str(tmp_path / "m.json"), "--out", str(tmp_path), "--mode", "x"]
    result = runner.invoke(app, args)
    assert result.exit_code == 1
    assert "unknown training mode 'x' (one of finetune, last-layer, random)" in result.output


def test_train_quantize_then_analyze_with_int8(
    tiny_bundle: Path, labelled_session: Path, tmp_path: Path
) -> None:
    import json
    import shutil

    pytest.importorskip("onnxruntime")
    bundle = tmp_path / "bundle"
    shutil.copytree(tiny_bundle, bundle)
    result = runner.invoke(
        app,
        [
            "train",
            "quantize",
            str(bundle),
            "--calibration",
            str(labelled_session),
            "--frames",
            "12",
            "--test",
            str(labelled_session),
            "--backend",
            "onnxruntime",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "12 calibration frames from 1 recording(s)" in result.output
    assert "frame accuracy on" in result.output and "SIMULATED" in result.output
    assert json.loads((bundle / "frame_cnn.int8.json").read_text())["calibration_frames"] == 12
    out = tmp_path / "report"
    args = ["analyze", str(labelled_session), "--models", str(bundle), "--out", str(out), "--no-reliance"]
    result = runner.invoke(app, [*args, "--precision", "int8", "--backend", "onnxruntime"])
    assert result.exit_code == 0, result.output
    assert "frame CNN: onnxruntime int8 on cpu\n" in result.output
    scoring = json.loads((out / "report.json").read_text())["signals"]["us"]["config"]["scoring"]
    assert scoring["precision"] == "int8" and scoring["export"] == str(bundle / "frame_cnn.int8.onnx")
    result = runner.invoke(app, [*args, "--precision", "int8", "--backend", "torch"])
    assert result.exit_code == 0, result.output
    assert "torch fp32 on cpu (int8 runs with openvino or onnxruntime only" in result.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--frames", "0"], "--frames must be at least 1"),
        (["--backend", "torch"], "int8 runs with openvino or onnxruntime"),
    ],
)
def test_train_quantize_refuses_bad_options(
    tiny_bundle: Path, labelled_session: Path, args: list[str], message: str
) -> None:
    command = ["train", "quantize", str(tiny_bundle), "--calibration", str(labelled_session), *args]
    result = runner.invoke(app, command)
    assert result.exit_code == 1 and message in result.output and "Traceback" not in result.output


def test_train_quantize_refuses_a_missing_recording_and_a_folder_without_a_bundle(
    tiny_bundle: Path, tmp_path: Path
) -> None:
    missing = tmp_path / "nothere.mcap"
    result = runner.invoke(app, ["train", "quantize", str(tiny_bundle), "--calibration", str(missing)])
    assert result.exit_code == 1 and "nothere.mcap: no such file or folder" in result.output
    assert not (tiny_bundle / "frame_cnn.int8.onnx").exists()
    result = runner.invoke(app, ["train", "quantize", str(tmp_path), "--calibration", str(missing)])
    assert result.exit_code == 1 and "no model bundle here" in result.output
    result = runner.invoke(app, ["analyze", str(missing), "--precision", "int4"])
    assert result.exit_code == 1 and "unknown --precision 'int4' (one of fp32, int8)" in result.output

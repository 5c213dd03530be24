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

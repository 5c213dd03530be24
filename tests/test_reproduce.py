"""`reproduce` end to end on a tiny simulated cohort, and its resumption."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from spinefuse.errors import ConfigError
from spinefuse.reproduce import OUTPUTS, STAGE_LOG, ReproduceConfig, reproduce
from spinefuse.train.cnn import CNNTrainConfig
from spinefuse.train.fusion import FusionTrainConfig


def _tiny() -> ReproduceConfig:
    cnn = CNNTrainConfig.quick(mode="random", epochs=1, input_size=(32, 32), max_frames_per_class=40)
    return ReproduceConfig.preset_config(
        "paper",
        quick=True,
        subjects=((1, 3), (2, 3), (3, 3)),
        frame_size=(40, 30),
        folds=2,
        cnn=cnn,
        fusion=FusionTrainConfig(epochs=1),
        facet_cnn=cnn,
        force_figures=False,
        facet=False,  # exercised by `spinefuse reproduce`; off here to keep the test near 2 minutes
    )


def test_reproduce_runs_end_to_end_then_resumes(tmp_path: Path) -> None:
    out = tmp_path / "results"
    config = _tiny()
    first = reproduce(out, config)
    assert first.skipped == []
    assert {"simulate", "cnn", "fusion", "bundle", "cohort", "figures", "summary"} <= set(first.ran)
    summary = (out / "summary.md").read_text()
    assert "SIMULATED" in summary and "Table IV" in summary and "Quick settings" in summary
    assert "| Fusion | 20/20 |" in summary  # the paper's numbers beside ours
    index = (out / "figures" / "index.md").read_text()
    assert "SIMULATED" in index and "table_iv" in index
    assert (out / "figures" / "signals_cases.png").is_file()
    log = json.loads((out / STAGE_LOG).read_text())
    assert log["stages"]["cnn"]["status"] == "ok"
    mtimes = {s: (out / p).stat().st_mtime_ns for s, p in OUTPUTS.items() if (out / p).is_file()}

    second = reproduce(out, config)
    assert second.ran == ["summary"]
    assert {"simulate", "cnn", "fusion", "bundle", "cohort", "figures"} <= set(second.skipped)
    for stage, mtime in mtimes.items():
        if stage != "summary":
            assert (out / OUTPUTS[stage]).stat().st_mtime_ns == mtime, stage
    assert len(json.loads((out / STAGE_LOG).read_text())["runs"]) == 2

    with pytest.raises(ConfigError, match="made with other settings"):
        reproduce(out, ReproduceConfig.preset_config("paper", quick=True, seed=5))


def test_quick_preset_is_small_and_unknown_presets_are_refused() -> None:
    quick = ReproduceConfig.preset_config("paper", quick=True)
    assert quick.frame_size == (96, 72) and quick.fusion_seeds == (0,) and quick.modes == ("random",)
    assert dict(quick.subjects) == {1: 6, 2: 4, 3: 4}
    assert "96×72" in quick.describe()
    with pytest.raises(ConfigError, match="unknown preset"):
        ReproduceConfig.preset_config("mine")

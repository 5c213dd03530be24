"""`reproduce` end to end on a tiny simulated cohort, and its resumption."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import spinefuse.reproduce as reproduce_module
from spinefuse.errors import ConfigError, DocumentError, SpinefuseError
from spinefuse.reproduce import OUTPUTS, STAGE_LOG, ReproduceConfig, reproduce
from spinefuse.train.cnn import CNNTrainConfig
from spinefuse.train.fusion import FusionTrainConfig


def _tiny() -> ReproduceConfig:
    cnn = CNNTrainConfig.preset(
        "quick", mode="random", epochs=1, input_size=(32, 32), max_frames_per_class=40
    )
    return ReproduceConfig.preset(
        "paper",
        quick=True,
        subjects=((1, 5), (2, 3), (3, 3)),  # 5 in Dataset 1: each CV fold keeps 2 training subjects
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
    fusion = json.loads((out / OUTPUTS["fusion"]).read_text())
    paper = {"force": ("Force", "18/20"), "us": ("US", "16/20"), "fusion": ("Fusion", "20/20")}
    for variant, (name, theirs) in paper.items():
        levels = [lv for session in fusion["sessions"][variant]["0"] for lv in session["levels"]]
        correct = sum(bool(lv["correct"]) for lv in levels)
        assert correct == fusion["correct_by_seed"][variant][0]
        assert f"| {name} | {theirs} | {correct}/{len(levels)} |" in summary, variant  # ours beside theirs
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
        reproduce(out, ReproduceConfig.preset("paper", quick=True, seed=5))


def test_quick_preset_is_small_and_unknown_presets_are_refused() -> None:
    quick = ReproduceConfig.preset("paper", quick=True)
    assert quick.frame_size == (96, 72) and quick.fusion_seeds == (0,) and quick.modes == ("random",)
    assert dict(quick.subjects) == {1: 6, 2: 4, 3: 4}
    assert "96×72" in quick.describe()
    with pytest.raises(ConfigError, match="unknown preset"):
        ReproduceConfig.preset("mine")


def _fake_results(out: Path, correct_by_seed: dict[str, list[int]]) -> None:
    """A fusion.json and cnn/study.json naming small files (what `_bundle` copies), two seeds a variant."""
    (out / "cnn").mkdir(parents=True)
    (out / "fusion").mkdir()
    cnn = out / "cnn" / "best.safetensors"
    cnn.write_bytes(b"cnn")
    cnn.with_suffix(".json").write_text("{}")
    (out / OUTPUTS["cnn"]).write_text(json.dumps({"checkpoint": str(cnn)}))
    checkpoints: dict[str, dict[str, str]] = {}
    for variant in ("fusion", "force", "us"):
        for seed in ("0", "1"):
            path = out / "fusion" / variant / f"seed{seed}.safetensors"
            path.parent.mkdir(exist_ok=True)
            path.write_bytes(f"{variant}{seed}".encode())
            path.with_suffix(".json").write_text("{}")
            checkpoints.setdefault(variant, {})[seed] = str(path)
    validation = {  # seed 1 is the better one on the validation subjects, for every variant
        v: {
            "0": {"val_correct": 8.0, "val_loss": 0.2, "best_epoch": 3.0},
            "1": {"val_correct": 10.0, "val_loss": 0.3, "best_epoch": 5.0},
        }
        for v in checkpoints
    }
    doc = {"checkpoints": checkpoints, "validation": validation, "correct_by_seed": correct_by_seed}
    (out / OUTPUTS["fusion"]).write_text(json.dumps(doc))


def test_the_bundle_seed_is_chosen_on_validation_never_on_test(tmp_path: Path) -> None:
    from spinefuse.reproduce import _bundle

    chosen = []
    for k, test_counts in enumerate(([20, 5], [5, 20], [0, 0])):  # test favours seed 0, seed 1, neither
        out = tmp_path / f"run{k}"
        _fake_results(out, {v: test_counts for v in ("fusion", "force", "us")})
        _bundle(out, _tiny())
        doc = json.loads((out / "bundle" / "bundle.json").read_text())
        chosen.append(doc["trained_on"]["seeds"])
        assert (out / "bundle" / "fusion.safetensors").read_bytes() == b"fusion1"
    assert chosen[0] == chosen[1] == chosen[2] == {"fusion": "1", "force": "1", "us": "1"}


def test_a_fusion_study_without_validation_scores_is_refused(tmp_path: Path) -> None:
    from spinefuse.reproduce import _bundle

    _fake_results(tmp_path, {v: [1, 2] for v in ("fusion", "force", "us")})
    doc = json.loads((tmp_path / OUTPUTS["fusion"]).read_text())
    del doc["validation"]
    (tmp_path / OUTPUTS["fusion"]).write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="no validation scores"):
        _bundle(tmp_path, _tiny())


def _fake_stages(monkeypatch: pytest.MonkeyPatch, calls: list[str], fail: set[str]) -> None:
    """Replace every stage but the summary by one that writes its output (or fails, for those in `fail`)."""
    for stage in ("simulate", "cnn", "fusion", "bundle", "cohort", "facet", "figures"):

        def run(out: Path, *args: object, stage: str = stage) -> None:
            calls.append(stage)
            if stage in fail:
                raise SpinefuseError(f"{stage} broke")
            (out / OUTPUTS[stage]).parent.mkdir(parents=True, exist_ok=True)
            (out / OUTPUTS[stage]).write_text("{}")

        monkeypatch.setattr(reproduce_module, f"_{stage}", run)


def test_a_failed_stage_is_run_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    _fake_stages(monkeypatch, calls, fail={"facet"})
    config = ReproduceConfig(facet=True)
    first = reproduce(tmp_path, config)
    assert first.failed == {"facet": "facet broke"} and "facet" not in first.ran
    assert json.loads((tmp_path / STAGE_LOG).read_text())["stages"]["facet"]["status"] == "failed"
    assert "the facet stage failed (facet broke)" in (tmp_path / "summary.md").read_text()

    calls.clear()
    _fake_stages(monkeypatch, calls, fail=set())
    second = reproduce(tmp_path, config)
    assert calls == ["facet"]  # the failed stage again, nothing else
    assert second.ran == ["facet", "summary"] and second.failed == {}
    assert json.loads((tmp_path / STAGE_LOG).read_text())["stages"]["facet"]["status"] == "ok"


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ('{"config_key": "abc", "stages": {', "not a valid stage log"),
        ("[1, 2]", "must hold a JSON object, not array"),
        ('{"stages": [1]}', "'stages' or 'runs' malformed"),
        ("", "not a valid stage log"),
    ],
)
def test_a_corrupt_stage_log_is_refused_naming_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, text: str, problem: str
) -> None:
    calls: list[str] = []
    _fake_stages(monkeypatch, calls, fail=set())
    (tmp_path / STAGE_LOG).write_text(text)
    with pytest.raises(DocumentError, match=problem) as err:
        reproduce(tmp_path, ReproduceConfig())
    assert str(err.value).startswith(f"{tmp_path / STAGE_LOG}: ") and err.value.reason == "corrupt"
    assert calls == [] and (tmp_path / STAGE_LOG).read_text() == text  # nothing ran, the log kept

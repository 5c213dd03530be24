"""The fusion study end to end on a tiny simulated cohort: sequences, three variants, Table IV files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.models.checkpoint import save_checkpoint
from spinefuse.models.frames import Preprocessing, build_frame_model
from spinefuse.models.mstcn import MSTCNConfig
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse.studies.fusion import load_sequences, run_fusion_study
from spinefuse.train.fusion import FusionTrainConfig


def _cnn(tmp_path: Path) -> Path:
    return save_checkpoint(
        tmp_path / "cnn",
        build_frame_model("resnet18"),
        {
            "architecture": "resnet18",
            "classes": ["gap", "vertebra"],
            "preprocessing": Preprocessing(input_size=(32, 32)).to_dict(),
        },
    )


def test_fusion_study_writes_table_iv_for_each_variant(tmp_path: Path) -> None:
    spec = CohortSpec(datasets=(2,), subjects={2: 3}, setpoints_n=(10.0,), speeds_mm_s=(40.0,))
    manifest = simulate_cohort(tmp_path / "cohort", spec=spec, seed=3, frame_size=(40, 30))
    cnn = _cnn(tmp_path)
    sequences, simulated, conditions = load_sequences(manifest, cnn, dataset=2)
    assert simulated and {k: len(v) for k, v in sequences.items()} == {"train": 1, "val": 1, "test": 1}
    assert set(conditions) == {s.session_id for part in sequences.values() for s in part}
    assert all("10 N, 40 mm/s" in c for c in conditions.values()), conditions
    base = FusionTrainConfig(epochs=2, network=MSTCNConfig(n_layers=3))
    study = run_fusion_study(
        sequences, tmp_path / "fusion", seeds=(0, 1), base=base, simulated=simulated, conditions=conditions
    )
    assert set(study.scores) == {"fusion", "force", "us"}
    for variant, by_seed in study.scores.items():
        assert set(by_seed) == {0, 1}
        assert all(len(per) == 1 and per[0].n_levels == 5 for per in by_seed.values()), variant
    text = (tmp_path / "fusion" / "fusion.md").read_text()
    assert "SIMULATED" in text
    paper = {"force": "| Force | 18/20 |", "us": "| US | 16/20 |", "fusion": "| Fusion | 20/20 |"}
    for variant, by_seed in study.scores.items():  # per seed, our count beside the paper's
        for seed, per in by_seed.items():
            ours = f"{sum(s.n_correct for s in per)}/{sum(s.n_levels for s in per)}"
            table = text.split(f"## Table IV, seed {seed}\n", 1)[1].split("\n## ", 1)[0]
            assert f"{paper[variant]} {ours} |" in table, (variant, seed)
    for variant, counts in study.correct_by_seed().items():
        assert f"| {', '.join(f'{c}/5' for c in counts)} | {np.mean(counts):.1f} ± " in text, variant
    assert "| position prior | " in text and "## Levels not correctly classified" in text
    test_id = sequences["test"][0].session_id
    assert f"- {test_id}: BMI " in text
    assert len(study.prior) == 1 and study.prior[0].n_levels == 5
    # decoded and raw argmax side by side; calibration before/after with the reliability diagram
    assert "| Fusion (raw argmax) | " in text and "## Calibration" in text
    assert "| Fusion | all | " in text and "ECE per level (T = 1 → T)" in text
    assert (tmp_path / "fusion" / "reliability.png").read_bytes()[:4] == b"\x89PNG"
    for variant, by_seed in study.raw_scores.items():
        assert set(by_seed) == {0, 1} and all(per[0].n_levels == 5 for per in by_seed.values()), variant
    for variant, by_seed in study.calibration.items():
        for seed, record in by_seed.items():
            assert record.temperature == pytest.approx(
                json.loads(Path(study.checkpoints[variant][seed]).with_suffix(".json").read_text())[
                    "calibration"
                ]["temperature"]
            )
            assert record.sample_correct.size == int((sequences["test"][0].classes >= 0).sum())
    doc = json.loads((tmp_path / "fusion" / "fusion.json").read_text())
    assert set(doc["raw_correct_by_seed"]) == {"fusion", "force", "us"}
    cal = doc["calibration"]["fusion"]["all"]
    assert 0.0 <= cal["ece_sample_before"] <= 1.0 and 0.0 <= cal["ece_level_after"] <= 1.0
    assert cal["abstained"] + cal["confident_wrong"] <= cal["n_levels"]
    assert len(doc["reliability"]["Fusion"]["sample_after"]["counts"]) == 15
    assert doc["conditions"] == {test_id: conditions[test_id]}
    assert set(doc["correct_by_seed"]) == {"fusion", "force", "us"}
    assert all(len(v) == 2 for v in doc["correct_by_seed"].values())
    for variant, by_seed in doc["validation"].items():  # what seeds are chosen on
        assert set(by_seed) == {"0", "1"}, variant
        assert all(0 <= v["val_correct"] <= 5 and 1 <= v["best_epoch"] <= 2 for v in by_seed.values())
    for seed, found in doc["comparisons"].items():
        pairs = found["pairs"]
        assert [(p["a"], p["b"]) for p in pairs] == [("Fusion", "Force"), ("Fusion", "US")], seed
        for p in pairs:
            fusion_correct = doc["sessions"]["fusion"][seed][0]["n_correct"]
            assert p["a_correct"] == fusion_correct and p["n_pairs"] == 5
            # one test subject: a difference is never a verdict, only identical results are a tie
            assert p["verdict"] in ("tie", "insufficient data") and p["n_subjects"] == 1
            assert (p["verdict"] == "tie") == (p["a_only"] == p["b_only"] == 0)
    assert "## Fusion against each single modality (paired per test level)" in text


def test_the_seed_is_chosen_on_validation_levels_then_loss() -> None:
    from spinefuse.studies.fusion import choose_seed

    assert choose_seed({0: {"val_correct": 4, "val_loss": 0.1}, 1: {"val_correct": 5, "val_loss": 0.9}}) == 1
    assert choose_seed({0: {"val_correct": 5, "val_loss": 0.3}, 2: {"val_correct": 5, "val_loss": 0.2}}) == 2
    assert choose_seed({3: {"val_correct": 5, "val_loss": 0.2}, 1: {"val_correct": 5, "val_loss": 0.2}}) == 1
    with pytest.raises(ConfigError, match="no validation scores"):
        choose_seed({})


def test_optimal_test_sessions_need_the_papers_parameters(tmp_path: Path) -> None:
    spec = CohortSpec(datasets=(2,), subjects={2: 3}, setpoints_n=(10.0,), speeds_mm_s=(40.0,))
    manifest = simulate_cohort(tmp_path / "cohort", spec=spec, seed=3, frame_size=(40, 30))
    with pytest.raises(ConfigError, match="split 'test' at the optimal parameters"):
        load_sequences(manifest, _cnn(tmp_path), dataset=2, test_sessions="optimal")

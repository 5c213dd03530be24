"""Fusion training: the three variants share the network; training learns levels on simulated signals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from spinefuse.fusion.sequence import Sequence1D
from spinefuse.io import Labels, LevelSegment
from spinefuse.models.checkpoint import load_state
from spinefuse.models.mstcn import MSTCN, MSTCNConfig
from spinefuse.train.fusion import FusionTrainConfig, make_sequence, predict, train_fusion


def _sequence(k: int, rng: np.random.Generator, force_noise: float, us_noise: float):  # type: ignore[no-untyped-def]
    """Signals of a simulated scan: force bumps and US plateaus over each level. The first level starts
    anywhere in 15-75 mm and the levels lie 28-40 mm apart, so where a level is can only be told from the
    signals, not from the position along the scan."""
    x = np.arange(0.0, 280.0, 1.0)
    centres = rng.uniform(15.0, 75.0) + np.concatenate([[0.0], np.cumsum(rng.uniform(28.0, 40.0, 4))])
    half = rng.uniform(8, 10, 5)
    levels = tuple(
        LevelSegment(name, float(c - h), float(c + h))
        for name, c, h in zip(("L5", "L4", "L3", "L2", "L1"), centres, half, strict=True)
    )
    inside = np.zeros_like(x)
    for c, h in zip(centres, half, strict=True):
        inside += np.exp(-0.5 * ((x - c) / h) ** 4)
    force = 0.5 + 0.4 * np.sin(np.pi * np.clip(inside, 0, 1)) + force_noise * rng.standard_normal(len(x))
    us = np.clip(inside, 0, 1) + us_noise * rng.standard_normal(len(x))
    valid = np.ones(len(x), dtype=bool)
    return make_sequence(f"s{k}", f"S{k}", x, force, us, valid, Labels(levels=levels))


def _position_prior(train: list[Sequence1D]) -> npt.NDArray[np.int64]:
    """What a model that ignores both signals can do best: the commonest class at each grid position."""
    classes = np.stack([seq.classes for seq in train])
    return np.array([np.bincount(c[c >= 0], minlength=7).argmax() for c in classes.T], dtype=np.int64)


def test_sequence_classes_follow_the_labels() -> None:
    seq = _sequence(0, np.random.default_rng(0), 0.0, 0.0)
    first = seq.labels.levels[0]
    assert seq.inputs.shape == (2, 280) and seq.inputs.dtype == np.float32
    assert seq.classes[int(first.start_mm) + 2] == 1  # L5
    assert seq.classes[0] == 0 and seq.classes[-1] == 0  # background before L5 and after L1
    gap_at = int((seq.labels.levels[0].end_mm + seq.labels.levels[1].start_mm) / 2)
    assert seq.classes[gap_at] == 6


def test_fusion_learns_levels_on_held_out_sequences(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    train = [_sequence(k, rng, 0.05, 0.1) for k in range(6)]
    val = [_sequence(10 + k, rng, 0.05, 0.1) for k in range(2)]
    test = [_sequence(20 + k, rng, 0.05, 0.1) for k in range(3)]
    config = FusionTrainConfig(variant="fusion", epochs=25, seed=0, network=MSTCNConfig(n_layers=6))
    run = train_fusion(train, val, config, tmp_path / "fusion")
    assert run.checkpoint is not None and run.best_epoch >= 1
    state, sidecar = load_state(run.checkpoint)
    model = MSTCN(MSTCNConfig(**sidecar["network"]))
    model.load_state_dict(state)
    from spinefuse.evaluate.levels import score_levels

    correct = sum(
        s.correct
        for seq in test
        for s in score_levels(predict(model, seq, "fusion"), seq.positions_mm, seq.labels)
    )
    # chance is ~0 of 15: a level must be named right and overlap its extent by more than half
    assert correct >= 10, correct
    prior = _position_prior(train)
    blind = sum(s.correct for seq in test for s in score_levels(prior, seq.positions_mm, seq.labels))
    assert blind <= 5, blind  # the levels move from session to session: position alone does not find them
    # what decoding and calibration need travels in the sidecar: durations and priors of the training
    # labels (levels 16-20 mm long, 28-40 mm apart: gaps of ~16 mm), the temperature fitted on validation
    assert 16.0 <= sidecar["durations"]["level_mm"]["typical_mm"] <= 20.0
    assert 14.0 <= sidecar["durations"]["gap_mm"]["typical_mm"] <= 22.0
    assert sidecar["durations"]["level_mm"]["n"] == 30 and "training labels" in sidecar["durations"]["source"]
    assert sum(sidecar["class_priors"]) == pytest.approx(1.0) and len(sidecar["class_priors"]) == 7
    cal = sidecar["calibration"]
    assert cal["temperature"] == run.temperature > 0 and cal["fitted_on"] == ["s10", "s11"]
    assert cal["val_nll_after"] <= cal["val_nll_before"] + 1e-9
    assert cal["n_samples"] == sum(int(np.sum(s.valid & (s.classes >= 0))) for s in val)
    assert sidecar["metrics"]["epoch"] == run.best_epoch
    # the decoded levels of a held-out sequence come once each, in order
    from spinefuse.fusion.localiser import load_localiser, localise

    loc = load_localiser(run.checkpoint)
    assert loc.temperature == run.temperature
    out = localise(loc, test[0], reliance=False)
    starts = [out.levels[name].start_mm for name in out.levels]
    assert starts == sorted(starts) and all(lv.n_runs == 1 for lv in out.levels.values())
    assert out.raw_classes is not None and out.constrained


def test_single_modality_variants_use_one_channel(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    seqs = [_sequence(k, rng, 0.05, 0.1) for k in range(3)]
    for variant in ("force", "us"):
        run = train_fusion(
            seqs[:2],
            seqs[2:],
            FusionTrainConfig(
                variant=variant,
                epochs=1,  # type: ignore[arg-type]
                network=MSTCNConfig(n_layers=3),
            ),
            tmp_path / variant,
        )
        assert run.checkpoint is not None
        _, sidecar = load_state(run.checkpoint)
        assert sidecar["network"]["in_channels"] == 1 and sidecar["inputs"] == [variant]


def test_a_simulated_session_becomes_a_labelled_sequence(tmp_path: Path) -> None:
    from spinefuse.io import open_session
    from spinefuse.models.checkpoint import save_checkpoint
    from spinefuse.models.frames import Preprocessing, build_frame_model
    from spinefuse.models.loading import load_frame_model
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.session import SimulationConfig, simulate_session
    from spinefuse.train.fusion import session_sequence

    subject = sample_subject(np.random.default_rng(5), "S5")
    simulate_session(subject, tmp_path / "s.mcap", config=SimulationConfig(frame_size=(48, 36)), seed=5)
    weights = save_checkpoint(
        tmp_path / "cnn",
        build_frame_model("resnet18"),
        {
            "architecture": "resnet18",
            "classes": ["gap", "vertebra"],
            "preprocessing": Preprocessing(input_size=(32, 32)).to_dict(),
        },
    )
    seq = session_sequence(
        open_session(tmp_path / "s.mcap"), load_frame_model(weights), session_id="s", subject_id="S5"
    )
    assert seq.inputs.shape[0] == 2 and seq.inputs.shape[1] == len(seq.positions_mm) > 150
    assert np.all(np.isfinite(seq.inputs))
    assert seq.valid.mean() > 0.9
    # every labelled level appears in the target, in order, and the sacrum is background
    present = [c for c in (1, 2, 3, 4, 5) if np.any(seq.classes == c)]
    assert present == [1, 2, 3, 4, 5]
    assert seq.classes[0] in (0, -100)

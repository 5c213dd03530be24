"""`train bundle --init BUNDLE`: networks start from that bundle's weights; refused when they do not fit."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from spinefuse.errors import ConfigError
from spinefuse.fusion.sequence import make_sequence
from spinefuse.io import Labels
from spinefuse.io.session import LevelSegment
from spinefuse.models.checkpoint import load_state, read_sidecar
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse.train.bundle import BundleTrainConfig, InitWeights, train_bundle
from spinefuse.train.cnn import CNNTrainConfig, train_model
from spinefuse.train.data import FrameSet
from spinefuse.train.fusion import FusionTrainConfig, localiser_network, train_fusion
from spinefuse_cli.main import app


def _frames(n: int, subject: str, seed: int) -> FrameSet:
    rng = np.random.default_rng(seed)
    return FrameSet(
        rng.integers(0, 255, (n, 32, 32), dtype=np.uint8),
        np.arange(n, dtype=np.int64) % 2,
        np.array([subject] * n),
    )


def _tiny_cnn() -> CNNTrainConfig:
    return CNNTrainConfig.preset(
        "quick", architecture="small_resnet", mode="random", epochs=1, input_size=(32, 32)
    )


def test_a_cnn_run_starts_from_the_init_weights(tiny_bundle: Path, tmp_path: Path) -> None:
    init = tiny_bundle / "frame_cnn.safetensors"
    still = replace(_tiny_cnn(), lr=0.0)  # nothing moves: the run gives back what it started from
    run = train_model(_frames(16, "A", 0), _frames(8, "B", 1), still, tmp_path / "run", init=init)
    assert run.checkpoint is not None
    got, side = load_state(run.checkpoint)
    want, init_side = load_state(init)
    learnt = [k for k in want if "running_" not in k and "num_batches" not in k]  # BatchNorm statistics move
    assert len(learnt) > 10 and all(bool((got[k] == want[k]).all()) for k in learnt)
    assert side["training"]["init"]["weights_sha256"] == init_side["weights_sha256"]


def test_an_init_cnn_of_another_architecture_or_size_is_refused(tiny_bundle: Path, tmp_path: Path) -> None:
    init = tiny_bundle / "frame_cnn.safetensors"
    with pytest.raises(ConfigError, match="choose --arch small_resnet"):
        train_model(
            _frames(4, "A", 0),
            _frames(4, "B", 1),
            replace(_tiny_cnn(), architecture="resnet18"),
            tmp_path / "a",
            init=init,
        )
    with pytest.raises(ConfigError, match="choose --input-size 32"):
        train_model(
            _frames(4, "A", 0),
            _frames(4, "B", 1),
            replace(_tiny_cnn(), input_size=(48, 48)),
            tmp_path / "b",
            init=init,
        )


def test_a_localiser_run_starts_from_the_init_weights(tiny_bundle: Path, tmp_path: Path) -> None:
    init = tiny_bundle / "us.safetensors"
    x = np.linspace(0.0, 200.0, 201)
    labels = Labels(
        levels=tuple(LevelSegment(n, 20.0 + 35 * k, 40.0 + 35 * k) for k, n in enumerate(("L5", "L4")))
    )
    seqs = [
        make_sequence(
            f"s{i}", f"S{i}", x, np.sin(x / 6 + i), np.cos(x / 6 + i), np.ones(x.size, bool), labels
        )
        for i in range(2)
    ]
    config = FusionTrainConfig(variant="us", epochs=1, lr=0.0, network=localiser_network(init))
    run = train_fusion(seqs[:1], seqs[1:], config, tmp_path / "us", init=init)
    assert run.checkpoint is not None
    got, side = load_state(run.checkpoint)
    want, init_side = load_state(init)
    assert all(bool((got[k] == want[k]).all()) for k in want)
    assert side["training"]["init"]["weights_sha256"] == init_side["weights_sha256"]
    with pytest.raises(ConfigError, match="cannot initialise the force localiser"):
        train_fusion(seqs[:1], seqs[1:], replace(config, variant="force"), tmp_path / "f", init=init)


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec = CohortSpec(datasets=(2,), subjects={2: 3}, setpoints_n=(15.0,), speeds_mm_s=(20.0,))
    return simulate_cohort(tmp_path_factory.mktemp("cohort"), spec=spec, seed=2, frame_size=(48, 36))


def test_train_bundle_init_starts_every_network_from_the_bundle(
    cohort: Path, tiny_bundle: Path, tmp_path: Path
) -> None:
    out = tmp_path / "lab"
    args = ["train", "bundle", str(cohort), "--out", str(out), "--init", str(tiny_bundle)]
    result = CliRunner().invoke(app, [*args, "--folds", "0", "--epochs", "1", "--fusion-epochs", "2"])
    assert result.exit_code == 0, result.output
    assert f"started from the weights of {tiny_bundle.resolve()}" in result.output.replace("\n", "")
    doc = json.loads((out / "bundle.json").read_text())
    init = InitWeights.of(tiny_bundle)
    assert doc["trained_on"]["init"] == init.record and doc["trained_on"]["recipe"]["init"] == str(
        tiny_bundle
    )
    side = read_sidecar(out / doc["frame_cnn"])
    assert side["architecture"] == "small_resnet" and side["preprocessing"]["input_size"] == [32, 32]
    assert side["training"]["init"]["weights_sha256"] == read_sidecar(init.frame_cnn)["weights_sha256"]
    for variant, rel in doc["localisers"].items():
        started = read_sidecar(out / rel)["training"]["init"]
        assert started["weights_sha256"] == read_sidecar(init.localisers[variant])["weights_sha256"], variant
    dropout = read_sidecar(out / "fusion_dropout.safetensors")["training"]["init"]
    assert dropout["path"] == str(init.dropout)


def test_init_of_another_architecture_is_refused_before_any_work(
    cohort: Path, tiny_bundle: Path, tmp_path: Path
) -> None:
    config = BundleTrainConfig(
        cnn=CNNTrainConfig.preset(
            "quick", architecture="resnet18", mode="random", epochs=1, input_size=(32, 32)
        ),
        folds=0,
        init=str(tiny_bundle),
    )
    with pytest.raises(ConfigError, match="cannot initialise a resnet18"):
        train_bundle(cohort, tmp_path / "b", config)
    assert not (tmp_path / "b").exists() and not (tmp_path / ".b.building").exists()

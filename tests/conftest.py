"""Shared fixtures: the real recordings under ../shared/external (skipped cleanly when absent)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

EXTERNAL = Path(__file__).resolve().parents[1].parent / "shared" / "external"


@pytest.fixture(scope="session", autouse=True)
def export_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Frame-CNN exports (models.backends) go to a temporary folder, not the user's cache."""
    import os

    path = tmp_path_factory.mktemp("export-cache")
    os.environ["SPINEFUSE_EXPORT_CACHE"] = str(path)
    os.environ["SPINEFUSE_VALIDATED_CACHE"] = str(tmp_path_factory.mktemp("validated-cache"))
    return path


@pytest.fixture(scope="session")
def external() -> Path:
    """The folder of real recordings nobody on this team wrote; skips the test when it is missing."""
    if not EXTERNAL.is_dir():
        pytest.skip(f"real data folder {EXTERNAL} is absent")
    return EXTERNAL


@pytest.fixture(scope="session")
def tiny_recipe() -> Any:
    """The default recipe shrunk to seconds (one family, 3 simulated subjects, 1 CNN epoch at 32 px,
    3 localiser epochs, no held-out family)."""
    from spinefuse.train.cnn import CNNTrainConfig
    from spinefuse.train.default import DefaultModelsConfig

    return DefaultModelsConfig(
        subjects=3,
        frame_size=(48, 36),
        cnn=CNNTrainConfig.preset(
            "quick",
            architecture="small_resnet",
            mode="random",
            epochs=1,
            input_size=(32, 32),
            max_frames_per_class=60,
        ),
        fusion_epochs=3,
        seed=4,
        families=("paper",),
        held_out_families=(),
    )


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory: pytest.TempPathFactory, tiny_recipe: Any) -> Path:
    """A model bundle from `tiny_recipe`: real models, not good ones."""
    from spinefuse.train.default import train_default_models

    return train_default_models(tmp_path_factory.mktemp("models") / "bundle", tiny_recipe).parent


@pytest.fixture(scope="session")
def labelled_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short simulated scan with frames, force and level labels."""
    import numpy as np

    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.session import SimulationConfig, simulate_session

    path = tmp_path_factory.mktemp("sessions") / "scan.mcap"
    subject = sample_subject(np.random.default_rng(5), "S-test")
    simulate_session(subject, path, config=SimulationConfig(frame_size=(48, 36)), seed=5, session_id="scan")
    return path

"""A real `Analysis` to report on, built once: a short simulated session (labelled, with frames), an
untrained frame CNN, three quickly trained localisers in a bundle, and the same session without frames."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from spinefuse.analyze import AnalyzeOptions, analyze_session
from spinefuse.fusion.bundle import ModelBundle, load_bundle, write_bundle
from spinefuse.fusion.localiser import LocaliseConfig
from spinefuse.io import open_session
from spinefuse.levels.scheme import TRUSTED_FIRST, Method
from spinefuse.models.checkpoint import save_checkpoint
from spinefuse.models.frames import Preprocessing, build_frame_model
from spinefuse.models.loading import load_frame_model
from spinefuse.models.mstcn import MSTCNConfig
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.results import Analysis
from spinefuse.signals.quality import SignalCheckConfig
from spinefuse.signals.settings import SignalSettings
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.session import SimulationConfig, simulate_session
from spinefuse.train.fusion import FusionTrainConfig, session_sequence, train_fusion

PROTOCOL = ScanProtocol(speed_mm_s=40.0)
"""Twice the default speed: ~8 s and ~250 frames for the whole lumbar spine."""
NETWORK = MSTCNConfig(n_stages=1, n_layers=4, n_maps=8)
"""A tiny localiser: 40 epochs take ~1 s and predict some levels, right and wrong."""
OPTIONS = AnalyzeOptions(
    scoring=ScoringConfig(threads=1),
    signal_check=SignalCheckConfig.preset("off"),
    levels=LocaliseConfig(abstain_below=0.25),
)
"""The frame CNN is untrained, so its probability carries no vertebral pattern and US-only would abstain;
the check is off here so that every method runs and renders (`checked` has it on). The tiny localisers'
confidences lie at 0.14-0.49: at 0.25 some of their levels are abstained and some reported (at the default
0.5 every level would be abstained)."""


@contextmanager
def one_thread() -> Iterator[None]:
    """Torch on one thread: on a loaded machine two threads make these small networks ~10x slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class Built(NamedTuple):
    bundle: ModelBundle
    path: Path
    """The labelled session with frames."""
    no_frames_path: Path
    """The same scan without ultrasound frames."""


@pytest.fixture(scope="session")
def built(tmp_path_factory: pytest.TempPathFactory) -> Built:
    root = tmp_path_factory.mktemp("report")
    subject = sample_subject(np.random.default_rng(0), "S1")
    path = root / "S1.mcap"
    simulate_session(subject, path, config=SimulationConfig(protocol=PROTOCOL, frame_size=(40, 30)), seed=1)
    no_frames = root / "S1-no-frames.mcap"
    simulate_session(subject, no_frames, config=SimulationConfig(protocol=PROTOCOL, frames=False), seed=1)
    models = root / "models"
    models.mkdir()
    cnn = save_checkpoint(
        models / "cnn",
        build_frame_model("resnet18"),
        {
            "architecture": "resnet18",
            "classes": ["gap", "vertebra"],
            "preprocessing": Preprocessing(input_size=(32, 32)).to_dict(),
        },
    )
    settings = SignalSettings()
    localisers: dict[Method, Path] = {}
    with one_thread():
        seq = session_sequence(
            open_session(path), load_frame_model(cnn), session_id="S1", subject_id="S1", settings=settings
        )
        for variant in TRUSTED_FIRST:
            config = FusionTrainConfig(variant=variant, epochs=40, lr=2e-2, network=NETWORK)
            run = train_fusion([seq], [seq], config, models / variant, signals=settings, simulated=True)
            assert run.checkpoint is not None
            localisers[variant] = run.checkpoint
    write_bundle(
        models, localisers=localisers, settings=settings, frame_cnn=cnn, trained_on={"simulated": True}
    )
    return Built(load_bundle(models), path, no_frames)


@pytest.fixture(scope="session")
def analysis(built: Built) -> Analysis:
    """The labelled session with frames: all three methods run."""
    with one_thread():
        out = analyze_session(built.path, built.bundle, OPTIONS)
    assert all(m.ran for m in out.methods.values())
    assert out.labels is not None and any(m.levels for m in out.methods.values())
    return out


@pytest.fixture(scope="session")
def no_frames(built: Built) -> Analysis:
    """The session without frames: US cannot run (its reason), fusion gives the force-only levels."""
    with one_thread():
        out = analyze_session(built.no_frames_path, built.bundle, OPTIONS)
    assert [v for v, m in out.methods.items() if m.ran] == ["fusion", "force"]
    assert out.methods["fusion"].fallback == "force"
    return out


@pytest.fixture(scope="session")
def unlabelled(analysis: Analysis) -> Analysis:
    """`analysis` as if the session had no labels."""
    methods = {v: replace(m, scores=None) for v, m in analysis.methods.items()}
    return replace(analysis, labels=None, methods=methods)


@pytest.fixture(scope="session")
def checked(built: Built) -> Analysis:
    """The labelled session with the signal check on: the untrained CNN's probability fails it."""
    with one_thread():
        return analyze_session(built.path, built.bundle, replace(OPTIONS, signal_check=SignalCheckConfig()))

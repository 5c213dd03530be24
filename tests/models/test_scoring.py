"""Frame scoring: loading checkpoints without unpickling, batched == per-frame, and the cost of the stride."""

from __future__ import annotations

import pickle
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from scipy.signal import find_peaks
from torch import nn

from spinefuse.errors import ConfigError, DocumentError, SpinefuseError
from spinefuse.io import open_session
from spinefuse.io.session import CallableFrameSource, FrameStream, ScalarTrack
from spinefuse.models.checkpoint import save_checkpoint
from spinefuse.models.frame_model import FrameModel
from spinefuse.models.frames import CLASSES, IMAGENET_MEAN, IMAGENET_STD, Preprocessing, build_frame_model
from spinefuse.models.loading import load_frame_model
from spinefuse.models.scoring import score_frames
from spinefuse.models.scoring_config import DEFAULT_STRIDE, ScoringConfig
from spinefuse.signals.ultrasound import UltrasoundFilterConfig, session_ultrasound_signal
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.corruptions import CorruptionRates
from spinefuse.sim.session import SimulationConfig, simulate_session

FRAME_NS = 33_333_333
STRIDE_BOUNDS = {"paper": 0.02, "spatial": 0.05}
"""Largest change of the low-passed ultrasound signal [probability] the default stride may cause, per filter
preset, on simulated 20 mm/s sessions (measured: <= 0.012 and <= 0.038, benchmarks/README.md)."""
REAL_STRIDE_BOUNDS = {"paper": 0.04, "spatial": 0.03}
"""The same on the real CSV scan's CNN probabilities (measured: 0.031 and 0.017)."""


def _stream(n: int, shape: tuple[int, int] = (90, 120), seed: int = 0) -> FrameStream:
    rng = np.random.default_rng(seed)
    images = [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n)]
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * FRAME_NS
    return FrameStream(CallableFrameSource(t, lambda i: images[i]), shape=shape)


def _tiny_resnet(seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    model: nn.Module = build_frame_model("resnet18")
    optimiser = torch.optim.Adam(model.parameters(), lr=5e-4)
    x = torch.randn(4, 3, 64, 64)
    loss = nn.functional.cross_entropy(model(x), torch.tensor([0, 1, 0, 1]))
    loss.backward()
    optimiser.step()  # one step: weights and batch-norm statistics differ from the initialisation
    return model.eval()


def _sidecar() -> dict[str, Any]:
    return {
        "architecture": "resnet18",
        "classes": ["gap", "vertebra"],
        "preprocessing": Preprocessing(input_size=(64, 64)).to_dict(),
    }


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, nn.Module]:
    model = _tiny_resnet()
    path = save_checkpoint(tmp_path_factory.mktemp("ckpt") / "model", model, _sidecar())
    return path, model


def test_train_save_load_gives_identical_predictions(checkpoint: tuple[Path, nn.Module]) -> None:
    path, model = checkpoint
    loaded = load_frame_model(path)
    assert loaded.architecture == "resnet18"
    assert loaded.classes == CLASSES
    assert loaded.vertebra_index == 1
    assert loaded.preprocessing.input_size == (64, 64)
    assert loaded.weights_sha256 == loaded.sidecar.weights_sha256
    assert not loaded.network().training
    x = torch.randn(5, 3, 64, 64)
    with torch.inference_mode():
        assert torch.equal(model(x), loaded.network()(x))
    # the sidecar and the stem name the same checkpoint
    assert load_frame_model(path.with_suffix(".json")).weights_sha256 == loaded.weights_sha256
    # scoring through the loaded model equals scoring the model that was saved
    own = FrameModel(model, Preprocessing(input_size=(64, 64)), "resnet18", CLASSES, {}, "")
    frames = _stream(6)
    a = score_frames(own, frames, ScoringConfig(stride=1, optimize=False)).probability
    b = score_frames(loaded, frames, ScoringConfig(stride=1, optimize=False)).probability
    np.testing.assert_array_equal(a, b)


def test_batched_scoring_equals_per_frame(checkpoint: tuple[Path, nn.Module]) -> None:
    model = load_frame_model(checkpoint[0])
    frames = _stream(11)
    batched = score_frames(model, frames, ScoringConfig(batch_size=4, stride=1))
    single = score_frames(model, frames, ScoringConfig(batch_size=1, stride=1))
    np.testing.assert_allclose(batched.probability, single.probability, rtol=0, atol=1e-5)
    # the per-frame reference without any scoring machinery: eager, one frame at a time
    with torch.no_grad():
        ref = [
            torch.softmax(model.network()(model.preprocessing.batch([f.image])), dim=1)[0, 1].item()
            for f in frames
        ]
    np.testing.assert_allclose(batched.probability, ref, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(batched.t_ns, frames.t_ns)


def test_optimised_network_matches_the_plain_one(checkpoint: tuple[Path, nn.Module]) -> None:
    model = load_frame_model(checkpoint[0])
    frames = _stream(7, seed=3)
    fast = score_frames(model, frames, ScoringConfig(stride=1, optimize=True))
    plain = score_frames(model, frames, ScoringConfig(stride=1, optimize=False))
    np.testing.assert_allclose(fast.probability, plain.probability, rtol=0, atol=1e-5)


def test_stride_scores_every_kth_and_the_last_frame_and_interpolates(
    checkpoint: tuple[Path, nn.Module],
) -> None:
    model = load_frame_model(checkpoint[0])
    frames = _stream(12)
    full = score_frames(model, frames, ScoringConfig(stride=1))
    strided = score_frames(model, frames, ScoringConfig(stride=5, batch_size=2))
    np.testing.assert_array_equal(strided.t_ns, frames.t_ns[[0, 5, 10, 11]])
    np.testing.assert_allclose(strided.probability, full.probability[[0, 5, 10, 11]], atol=1e-5)
    per_frame = strided.per_frame()
    assert per_frame.shape == (12,)
    np.testing.assert_allclose(per_frame[[0, 5, 10, 11]], strided.probability)
    expected = full.probability[0] + (full.probability[5] - full.probability[0]) * 2 / 5
    assert per_frame[2] == pytest.approx(expected, abs=1e-5)
    track = strided.to_track()
    np.testing.assert_array_equal(track.t_ns, frames.t_ns)
    assert strided.config["stride"] == 5 and strided.model["architecture"] == "resnet18"


def test_progress_reports_stream_frames(checkpoint: tuple[Path, nn.Module]) -> None:
    model = load_frame_model(checkpoint[0])
    calls: list[tuple[int, int]] = []
    score_frames(
        model, _stream(10), ScoringConfig(stride=2, batch_size=2), progress=lambda d, t: calls.append((d, t))
    )
    assert calls[-1] == (10, 10)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert all(t == 10 for _, t in calls)


def test_scoring_streams_one_batch_at_a_time(
    checkpoint: tuple[Path, nn.Module], monkeypatch: pytest.MonkeyPatch
) -> None:
    model = load_frame_model(checkpoint[0])
    sizes: list[int] = []

    def spying(method: Any) -> Any:
        def spy(self: Preprocessing, images: list[Any]) -> Any:
            sizes.append(len(images))
            return method(self, images)

        return spy

    # torch preprocesses with `batch`, the ONNX backends with `batch_array`: one of them runs per batch
    monkeypatch.setattr(Preprocessing, "batch", spying(Preprocessing.batch))
    monkeypatch.setattr(Preprocessing, "batch_array", spying(Preprocessing.batch_array))
    scores = score_frames(model, _stream(40), ScoringConfig(stride=2, batch_size=8))
    assert sizes == [8, 8, 5] and len(scores) == 21  # 20 every-other frames and the last


def test_input_size_override_and_threads_restored(checkpoint: tuple[Path, nn.Module]) -> None:
    model = load_frame_model(checkpoint[0])
    before = torch.get_num_threads()
    scores = score_frames(model, _stream(3), ScoringConfig(stride=1, input_size=(48, 48), threads=1))
    assert scores.config["input_size"] == [48, 48]
    assert scores.config["threads"] == 1
    assert torch.get_num_threads() == before
    assert np.all((scores.probability >= 0) & (scores.probability <= 1))


def test_loading_never_unpickles(
    checkpoint: tuple[Path, nn.Module], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path, model = checkpoint
    pt = tmp_path / "model.pt"
    torch.save(model.state_dict(), pt)  # written before torch.load is disabled
    renamed = tmp_path / "renamed.safetensors"
    renamed.write_bytes(pt.read_bytes())
    renamed.with_suffix(".json").write_text('{"architecture": "resnet18"}')
    raw = tmp_path / "raw.safetensors"
    raw.write_bytes(pickle.dumps({"not": "tensors"}))
    raw.with_suffix(".json").write_text('{"architecture": "resnet18"}')

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("torch.load was called")

    monkeypatch.setattr(torch, "load", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    with pytest.raises(SpinefuseError, match="never unpickles"):
        load_frame_model(pt)
    with pytest.raises(SpinefuseError, match="not a safetensors file"):
        load_frame_model(renamed)
    with pytest.raises(SpinefuseError, match="not a safetensors file"):
        load_frame_model(raw)
    assert load_frame_model(path).architecture == "resnet18"  # the real checkpoint loads without torch.load


def test_broken_sidecars_are_refused(checkpoint: tuple[Path, nn.Module], tmp_path: Path) -> None:
    _, model = checkpoint
    no_arch = save_checkpoint(
        tmp_path / "a", model, {k: v for k, v in _sidecar().items() if k != "architecture"}
    )
    with pytest.raises(DocumentError, match=r"a\.json: not a valid checkpoint sidecar: .*'architecture'"):
        load_frame_model(no_arch)
    wrong = save_checkpoint(tmp_path / "b", model, _sidecar() | {"architecture": "densenet121"})
    with pytest.raises(ConfigError, match="do not fit a densenet121"):
        load_frame_model(wrong)
    no_class = save_checkpoint(tmp_path / "c", model, _sidecar() | {"classes": ["gap", "bone"]})
    with pytest.raises(ConfigError, match="vertebra"):
        load_frame_model(no_class)
    with pytest.raises(ConfigError, match="not found"):
        load_frame_model(tmp_path / "missing.safetensors")


# --- the stride: its cost on the low-passed ultrasound signal -------------------------------------------


class MeanIntensity(nn.Module):
    """A deterministic stand-in for a frame CNN: the vertebra logit falls with the mean gray level of the
    window beneath the image centre (the spinous process's acoustic shadow darkens it). Its output varies from
    frame to frame with the speckle, about as much as a real CNN's (frame-to-frame std ~0.05–0.09, against
    0.057 for the authors' CNN in the real CSV scan)."""

    def __init__(self, centre_gray: float = 125.0, scale_gray: float = 5.0) -> None:
        super().__init__()
        self.centre_gray = centre_gray
        self.scale_gray = scale_gray

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        gray = (x[:, 0] * IMAGENET_STD[0] + IMAGENET_MEAN[0]) * 255.0
        mean = gray[:, h // 4 : 3 * h // 4, 3 * w // 8 : 5 * w // 8].mean(dim=(1, 2))
        z = (self.centre_gray - mean) / self.scale_gray
        return torch.stack([torch.zeros_like(z), z], dim=1)


def stand_in(input_size: tuple[int, int]) -> FrameModel:
    return FrameModel(
        MeanIntensity().eval(), Preprocessing(input_size=input_size), "stand-in", CLASSES, {}, ""
    )


@pytest.mark.parametrize("seed", [1, 2])
def test_default_stride_changes_the_ultrasound_signal_little(tmp_path: Path, seed: int) -> None:
    subject = sample_subject(np.random.default_rng(seed), f"S{seed}", bmi=22.0 + 2 * seed)
    config = SimulationConfig(frame_size=(160, 120), corruptions=CorruptionRates.preset("paper"))
    simulate_session(subject, tmp_path / "s.mcap", config=config, seed=seed)
    session = open_session(tmp_path / "s.mcap")
    assert session.frames is not None
    model = stand_in((120, 160))
    scores = {
        k: score_frames(model, session.frames, ScoringConfig(stride=k)) for k in (1, 2, DEFAULT_STRIDE, 10)
    }
    for name, bound in STRIDE_BOUNDS.items():
        filt = UltrasoundFilterConfig.preset(name)
        base = session_ultrasound_signal(session, scores[1], config=filt)
        assert np.nanmax(base.values) - np.nanmin(base.values) > 0.2  # the stand-in sees the vertebrae
        errors = {}
        for k, sc in scores.items():
            signal = session_ultrasound_signal(session, sc, config=filt)
            assert signal.config["stride"] == k
            both = base.valid & signal.valid
            assert both.sum() > 0.95 * base.valid.sum()
            errors[k] = float(np.max(np.abs(signal.values - base.values)[both]))
        assert errors[DEFAULT_STRIDE] < bound, (name, errors)
        assert errors[2] < errors[10]  # the measurement is sensitive: a coarse stride does cost accuracy


@pytest.mark.external
def test_default_stride_on_the_real_cnn_probabilities(external: Path) -> None:
    """The authors' own per-frame CNN output (27.5 fps, 5 mm/s): keep every 3rd value, interpolate the rest
    as `score_frames` does, compare the ultrasound signals."""
    session = open_session(external / "spine-us" / "Move_thread_output0.csv")
    track = session.probability
    assert track is not None
    t = (track.t_ns - track.t_ns[0]).astype(float)
    keep = np.zeros(len(track), dtype=bool)
    keep[::DEFAULT_STRIDE] = True
    keep[-1] = True
    strided = ScalarTrack(track.t_ns, np.interp(t, t[keep], track.values[keep]), track.name)
    for name, bound in REAL_STRIDE_BOUNDS.items():
        filt = UltrasoundFilterConfig.preset(name)
        base = session_ultrasound_signal(session, config=filt)
        got = session_ultrasound_signal(replace(session, probability=strided), config=filt)
        both = base.valid & got.valid
        assert np.max(np.abs(got.values - base.values)[both]) < bound
        # every clear peak (prominence >= 0.1) is still there, within 2 mm (the grid step is 1 mm)
        strong = base.positions_mm[find_peaks(np.nan_to_num(base.values), prominence=0.1)[0]]
        found = got.positions_mm[find_peaks(np.nan_to_num(got.values), prominence=0.02)[0]]
        assert len(strong) >= 10
        assert np.max(np.min(np.abs(strong[:, None] - found[None, :]), axis=1)) <= 2.0


def test_reusing_runners_makes_one_runner_per_model_and_settings(tiny_bundle: Path) -> None:
    """Inside `reusing_runners` (a warm cohort worker) scorers of the same model and settings share one
    runner; other settings, another model object, or outside it: a new one."""
    from spinefuse.fusion.bundle import load_bundle
    from spinefuse.models.scoring import IncrementalScorer, reusing_runners

    model = load_bundle(tiny_bundle).frame_model
    assert model is not None
    config = ScoringConfig(backend="torch", threads=1)
    with reusing_runners():
        first = IncrementalScorer(model, config).runner
        assert IncrementalScorer(model, config).runner is first
        with reusing_runners():  # nested: the same cache
            assert IncrementalScorer(model, config).runner is first
        assert IncrementalScorer(model, replace(config, threads=2)).runner is not first
        other = load_bundle(tiny_bundle).frame_model
        assert other is not None and IncrementalScorer(other, config).runner is not first
    assert IncrementalScorer(model, config).runner is not first

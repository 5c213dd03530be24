"""Frame-CNN backends: the same probabilities and levels as torch, cached exports, clean fallbacks."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

from spinefuse.errors import ConfigError, DecodeError
from spinefuse.io.session import CallableFrameSource, FrameStream
from spinefuse.models import backends
from spinefuse.models.backends import (
    CPU_ORDER,
    available,
    export_dir,
    export_onnx,
    int8_path,
    quantize_frame_model,
    select_backend,
)
from spinefuse.models.checkpoint import save_checkpoint
from spinefuse.models.frames import Preprocessing, build_frame_model
from spinefuse.models.loading import load_frame_model
from spinefuse.models.scoring import IncrementalScorer, score_frames
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse_cli.main import app

FRAME_NS = 33_333_333
CPU_BACKENDS = [b for b in ("openvino", "onnxruntime") if available(b)]


def _images(n: int, shape: tuple[int, int] = (90, 120), seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, shape, dtype=np.uint8)
    # speckle-like frames that differ enough for the network's output to vary from frame to frame
    return [np.roll(base, 9 * i, axis=1) // (1 + i % 3) for i in range(n)]


def _stream(images: list[np.ndarray], calls: list[int] | None = None) -> FrameStream:
    def fetch(i: int) -> np.ndarray:
        if calls is not None:
            calls.append(i)
        return images[i]

    t = 1_000_000_000 + np.arange(len(images), dtype=np.int64) * FRAME_NS
    return FrameStream(CallableFrameSource(t, fetch), shape=images[0].shape)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(1)
    model: nn.Module = build_frame_model("resnet18")
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    x = torch.randn(8, 3, 48, 48)
    for _ in range(2):  # weights and batch-norm statistics move away from the initialisation
        optimiser.zero_grad()
        nn.functional.cross_entropy(model(x), torch.tensor([0, 1] * 4)).backward()
        optimiser.step()
    sidecar = {
        "architecture": "resnet18",
        "classes": ["gap", "vertebra"],
        "preprocessing": Preprocessing(input_size=(48, 48)).to_dict(),
    }
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "cnn", model.eval(), sidecar)


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_backend_probabilities_equal_torch(checkpoint: Path, backend: str, tmp_path: Path) -> None:
    model = load_frame_model(checkpoint)
    frames = _stream(_images(13))
    root = str(tmp_path / "exports")
    ref = score_frames(model, frames, ScoringConfig(stride=1, batch_size=5, backend="torch", device="cpu"))
    assert ref.config["backend"] == "torch"
    assert np.ptp(ref.probability) > 1e-3  # the frames are told apart: the comparison means something
    got = score_frames(
        model, frames, ScoringConfig(stride=1, batch_size=5, backend=backend, device="cpu", export_root=root)
    )
    assert got.config["backend"] == backend and got.config["backend_note"] == ""
    assert got.config["precision"] == "fp32"
    np.testing.assert_allclose(got.probability, ref.probability, rtol=0, atol=1e-4)
    np.testing.assert_array_equal(got.t_ns, ref.t_ns)
    # the export is keyed by the checkpoint's weight hash and input size, and reused
    folder = export_dir(model, (48, 48), Path(root))
    assert Path(got.config["export"]) == folder / "model.onnx"
    assert folder.name.endswith("-48x48")
    stamp = (folder / "model.onnx").stat().st_mtime_ns
    assert export_onnx(model, (48, 48), Path(root)) == folder / "model.onnx"
    assert (folder / "model.onnx").stat().st_mtime_ns == stamp
    assert not list(folder.glob("*.partial"))
    # other weights get another folder
    other = load_frame_model(checkpoint)
    other_module = build_frame_model("resnet18").eval()
    from dataclasses import replace

    in_memory = replace(other, module=other_module, path=None, weights_sha256="")
    assert export_dir(in_memory, (48, 48), Path(root)) != folder


def test_auto_order_and_fallbacks(monkeypatch: pytest.MonkeyPatch) -> None:
    installed = [b for b in CPU_ORDER if available(b)]
    assert select_backend("auto", "cpu", "resnet18").backend == installed[0]
    assert select_backend("auto", "cuda", "resnet18").backend == "torch"
    assert select_backend("auto", "cpu", "stand-in").backend == "torch"  # not exportable by design
    with pytest.raises(ConfigError, match="CPU only"):
        select_backend("openvino", "cuda:0", "resnet18")
    with pytest.raises(ConfigError, match="unknown backend 'tensorrt'"):
        select_backend("tensorrt", "cpu", "resnet18")
    monkeypatch.setattr(backends, "available", lambda name: name == "torch")
    choice = select_backend("openvino", "cpu", "resnet18")
    assert choice.backend == "torch"
    assert "'openvino' package is not installed (pip install openvino); using 'torch'" in choice.reason
    assert select_backend("auto", "cpu", "resnet18").backend == "torch"
    monkeypatch.setattr(backends, "available", lambda name: name != "openvino")
    assert select_backend("openvino", "cpu", "resnet18").backend == "onnxruntime"


def test_missing_backend_scores_with_the_next_and_says_why(
    checkpoint: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    model = load_frame_model(checkpoint)
    monkeypatch.setattr(backends, "available", lambda name: name == "torch")
    with caplog.at_level(logging.WARNING, logger="spinefuse"):
        scores = score_frames(model, _stream(_images(4)), ScoringConfig(stride=1, backend="onnxruntime"))
    assert scores.config["backend"] == "torch" and scores.config["backend_requested"] == "onnxruntime"
    assert "pip install onnxruntime" in scores.config["backend_note"]
    assert any("pip install onnxruntime" in r.getMessage() for r in caplog.records)
    assert len(scores) == 4 and np.all((scores.probability > 0) & (scores.probability < 1))


def test_a_failing_export_falls_back_to_torch(checkpoint: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if not CPU_BACKENDS:
        pytest.skip("neither openvino nor onnxruntime is installed")

    def broken(*_args: Any, **_kwargs: Any) -> Path:
        raise RuntimeError("exporter exploded")

    monkeypatch.setattr("spinefuse.models.runners.export_onnx", broken)
    scorer = IncrementalScorer(load_frame_model(checkpoint), ScoringConfig(backend=CPU_BACKENDS[0]))
    assert scorer.runner.backend == "torch"
    assert "exporter exploded" in scorer.backend_note and "using torch" in scorer.backend_note


def test_only_the_strided_frames_are_decoded_once(checkpoint: Path) -> None:
    model = load_frame_model(checkpoint)
    calls: list[int] = []
    scores = score_frames(model, _stream(_images(14), calls), ScoringConfig(stride=3, batch_size=2))
    assert calls == [0, 3, 6, 9, 12, 13]
    np.testing.assert_array_equal(scores.t_ns, 1_000_000_000 + np.array(calls) * FRAME_NS)
    # the same probabilities without the prefetch thread
    inline = score_frames(model, _stream(_images(14)), ScoringConfig(stride=3, batch_size=2, prefetch=0))
    np.testing.assert_allclose(inline.probability, scores.probability, rtol=0, atol=1e-6)


def test_a_decode_error_in_the_prefetch_thread_reaches_the_caller(checkpoint: Path) -> None:
    images = _images(10)

    def fetch(i: int) -> np.ndarray:
        if i == 6:
            raise DecodeError(Path("x.mcap"), "frame 6: truncated")
        return images[i]

    t = np.arange(10, dtype=np.int64) * FRAME_NS
    frames = FrameStream(CallableFrameSource(t, fetch))
    with pytest.raises(DecodeError, match="frame 6"):
        score_frames(load_frame_model(checkpoint), frames, ScoringConfig(stride=1, batch_size=2))


def test_int8_export_runs_and_stays_close(checkpoint: Path, tmp_path: Path) -> None:
    if not CPU_BACKENDS:
        pytest.skip("neither openvino nor onnxruntime is installed")
    pytest.importorskip("onnxruntime")
    model = load_frame_model(checkpoint)
    root = tmp_path / "exports"
    frames = _stream(_images(12, seed=5))
    config = ScoringConfig(stride=1, backend=CPU_BACKENDS[0], export_root=str(root), precision="int8")
    before = score_frames(model, frames, config)  # no int8 export yet: fp32, and the reason
    assert before.config["precision"] == "fp32"
    assert "no int8 model of these weights" in before.config["backend_note"]
    path = quantize_frame_model(model, _images(16, seed=9), root=root)
    assert path == int8_path(model, (48, 48), root) and path.with_suffix(".json").is_file()
    after = score_frames(model, frames, config)
    assert after.config["precision"] == "int8" and after.config["export"] == str(path)
    # int8 rounding moves the probabilities, but not far (this small model: within 0.1)
    assert 0 < np.max(np.abs(after.probability - before.probability)) < 0.1


def test_every_backend_gives_the_same_levels(labelled_session: Path, tiny_bundle: Path) -> None:
    from spinefuse.analyze import AnalyzeOptions, analyze_session
    from spinefuse.fusion.bundle import load_bundle

    bundle = load_bundle(tiny_bundle)

    def run(backend: str) -> Any:
        options = AnalyzeOptions(ScoringConfig(backend=backend, device="cpu"), reliance=False)
        return analyze_session(labelled_session, bundle, options)

    ref = run("torch")
    assert ref.signals.us is not None
    for backend in CPU_BACKENDS:
        got = run(backend)
        assert got.signals.us is not None
        assert got.signals.us.config["scoring"]["backend"] == backend
        assert got.frame_scoring == f"{backend} fp32 on cpu"
        np.testing.assert_allclose(got.signals.us.raw, ref.signals.us.raw, rtol=0, atol=1e-4, equal_nan=True)
        for variant, method in ref.methods.items():
            assert [lv.level for lv in got.methods[variant].levels] == [lv.level for lv in method.levels]
            for a, b in zip(got.methods[variant].levels, method.levels, strict=True):
                assert (a.start_mm, a.end_mm) == (b.start_mm, b.end_mm)


def test_the_command_line_says_where_the_frame_cnn_ran_and_why(
    labelled_session: Path, tiny_bundle: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(backends, "available", lambda name: name == "torch")
    args = ["analyze", str(labelled_session), "--models", str(tiny_bundle), "--out", str(tmp_path / "r")]
    result = CliRunner().invoke(app, [*args, "--backend", "onnxruntime", "--no-signal-check"])
    assert result.exit_code == 0, result.output
    line = next(x for x in result.output.splitlines() if x.startswith("frame CNN:"))
    assert line.startswith("frame CNN: torch fp32 on cpu (") and "pip install onnxruntime" in line


def test_unknown_backend_on_the_command_line_is_one_clean_error(labelled_session: Path) -> None:
    result = CliRunner().invoke(app, ["analyze", str(labelled_session), "--backend", "tensorrt"])
    assert result.exit_code == 1
    assert result.output.count("Error:") == 1
    assert "unknown backend 'tensorrt'" in result.output and "openvino" in result.output
    assert "Traceback" not in result.output


def test_a_cached_export_defers_building_the_torch_module(checkpoint: Path) -> None:
    """With an export of the weights in the cache, loading needs no torchvision model; torch still can run."""
    eager = load_frame_model(checkpoint)
    export_onnx(eager, (48, 48))  # the default cache (tests: a temporary folder)
    lazy = load_frame_model(checkpoint)
    assert lazy.module is None and lazy.loader is not None
    if CPU_BACKENDS:
        scorer = IncrementalScorer(lazy, ScoringConfig(backend=CPU_BACKENDS[0]))
        assert scorer.runner.backend == CPU_BACKENDS[0]
        assert not lazy._prepared  # scoring with the export built no module
    frames = _stream(_images(5))
    a = score_frames(lazy, frames, ScoringConfig(stride=1, backend="torch"))
    b = score_frames(eager, frames, ScoringConfig(stride=1, backend="torch"))
    np.testing.assert_allclose(a.probability, b.probability, rtol=0, atol=1e-6)
    assert lazy.network() is lazy.network()  # built once


def test_the_gpu_preprocessing_equals_the_cpu_one() -> None:
    """The CUDA path stacks raw frames and resizes them on the device; run here on the CPU tensors."""
    prep = Preprocessing(input_size=(40, 56))
    for dtype, scale in ((np.uint8, 255.0), (np.uint16, 65535.0)):
        images = [img.astype(dtype) * (257 if dtype == np.uint16 else 1) for img in _images(3)]
        raw = prep.stack_raw(images)
        assert raw is not None and raw[1] == scale and raw[0].shape == (3, 1, 90, 120)
        np.testing.assert_allclose(
            prep.from_raw(raw[0], raw[1]).numpy(), prep.batch(images).numpy(), rtol=0, atol=1e-6
        )
    rgb = np.zeros((90, 120, 3), dtype=np.uint8)
    assert prep.stack_raw([rgb]) is None  # colour frames take the CPU path
    assert prep.stack_raw([np.zeros((90, 120), np.uint8), np.zeros((80, 120), np.uint8)]) is None


def test_online_scoring_reads_the_last_frame_once(checkpoint: Path) -> None:
    model = load_frame_model(checkpoint)
    calls: list[int] = []
    frames = _stream(_images(8), calls)
    scorer = IncrementalScorer(model, ScoringConfig(stride=3, backend="torch"))
    scored = [i for i, f in enumerate(frames) if scorer.offer(f, i, last=i == 7) is not None]
    assert scored == [0, 3, 6, 7]
    online = scorer.finish(frames)
    assert calls == list(range(8))  # every frame fetched once: finish did not read frame 7 again
    offline = score_frames(model, _stream(_images(8)), ScoringConfig(stride=3, backend="torch"))
    np.testing.assert_array_equal(online.t_ns, offline.t_ns)
    np.testing.assert_allclose(online.probability, offline.probability, rtol=0, atol=1e-5)


@pytest.mark.parametrize("backend", [*CPU_BACKENDS, "torch"])
def test_numpy_blas_runs_on_one_thread_while_an_onnx_runtime_scores(
    checkpoint: Path, backend: str, tmp_path: Path
) -> None:
    threadpoolctl = pytest.importorskip("threadpoolctl")

    def blas_threads() -> int:
        infos = threadpoolctl.threadpool_info()
        return max(info["num_threads"] for info in infos if info["user_api"] == "blas")

    seen: list[int] = []
    images = _images(6)

    def fetch(i: int) -> np.ndarray:
        seen.append(blas_threads())  # read in the prefetch thread, as the frames are decoded
        return images[i]

    before = blas_threads()
    t = 1_000_000_000 + np.arange(len(images), dtype=np.int64) * FRAME_NS
    config = ScoringConfig(stride=1, batch_size=2, backend=backend, export_root=str(tmp_path / "exports"))
    score_frames(load_frame_model(checkpoint), FrameStream(CallableFrameSource(t, fetch)), config)
    assert blas_threads() == before  # restored afterwards
    if backend == "torch" or before == 1:
        assert set(seen) == {before}
    else:
        assert set(seen) == {1}


@pytest.mark.skipif("openvino" not in CPU_BACKENDS, reason="openvino is not installed")
def test_openvino_is_imported_with_its_telemetry_off_unless_the_user_asked_for_it(tmp_path: Path) -> None:
    import json
    import os
    import subprocess
    import sys

    def telemetry_threads(code: str, optout: str | None) -> list[str]:
        script = code + (
            "\nimport json, threading, time\ntime.sleep(0.3)\n"
            "print(json.dumps([t.name for t in threading.enumerate() if 'telemetry' in t.name]))"
        )
        # openvino_telemetry stays quiet in a CI job it recognises; this asks as a user's shell would
        quiet = ("OPENVINO_TELEMETRY_OPTOUT", "CI", "TF_BUILD", "JENKINS_URL")
        env = {k: v for k, v in os.environ.items() if k not in quiet and k.lower() != "no_proxy"}
        # whatever a sender tries goes to a closed local port (urllib honours these), and what it writes
        # to a home folder lands here: the test sees the thread without anything leaving the machine
        closed = "http://127.0.0.1:9"
        env |= {"HOME": str(tmp_path), "https_proxy": closed, "HTTPS_PROXY": closed}
        env |= {"http_proxy": closed, "HTTP_PROXY": closed}
        if optout is not None:
            env["OPENVINO_TELEMETRY_OPTOUT"] = optout
        done = subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120
        )
        assert done.returncode == 0, done.stderr
        return list(json.loads(done.stdout.strip().splitlines()[-1]))

    if not telemetry_threads("import openvino", None):
        pytest.skip("a plain import of openvino starts no telemetry sender here")
    ours = "from spinefuse.models.backends import import_openvino\nimport_openvino()"
    assert telemetry_threads(ours, None) == []
    assert telemetry_threads(ours, "0")  # the user's own choice stands

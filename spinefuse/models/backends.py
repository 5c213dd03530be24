"""Inference backends of the frame CNN: torch (CPU or CUDA), OpenVINO and ONNX Runtime (CPU).

Which one runs (`select_backend`):

* `backend='auto'`: on a CUDA device, torch; on the CPU, the first of `CPU_ORDER` (OpenVINO, ONNX Runtime,
  torch) whose package is installed. OpenVINO comes first because it was the fastest on the 2-core
  development machine (benchmarks/README.md, "bench_analyze.py"). Models of architectures outside the
  registry (test stand-ins) run with torch.
* `backend='torch' | 'openvino' | 'onnxruntime'`: that one; when its package is missing, or exporting
  the network fails, the next of `CPU_ORDER` runs and the reason is logged (a warning) and recorded with
  the scores. ONNX Runtime and OpenVINO run on the CPU only.

OpenVINO and ONNX Runtime run an ONNX export of the network. It is derived from the loaded weights and
cached under `export_root()` (`$SPINEFUSE_EXPORT_CACHE`, else `$XDG_CACHE_HOME/spinefuse/export`) in a
folder named by a hash of the weights (the checkpoint's safetensors SHA-256), the architecture and the
input size; it is written to a temporary name and renamed into place, so concurrent runs never see a
partial file. Its probabilities agree with torch's within 1e-4 (tests/models/test_backends.py).

int8 (`precision='int8'`): `quantize_frame_model` makes a post-training static int8 (QDQ) version of the
export from calibration frames (ONNX Runtime's quantiser, per-channel weights) and stores it beside the
fp32 export, or where `out` says (a bundle's `frame_cnn.int8.onnx`: `train.quantize.quantize_bundle`,
`spinefuse train quantize`); both ONNX Runtime and OpenVINO run it. Which int8 model runs
(`runners.make_runner`): the one attached to the frame model (a bundle's, `FrameModel.int8_model`) when its
sidecar's fp32 weights hash and input size match (`check_int8_model`), else the export cache's
(`int8_path`); without either, scoring runs fp32 and says why. Its cost in frame accuracy is measured by
`spinefuse train quantize --test` and stated in benchmarks/README.md.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import secrets
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from ..arrays import Float32Array
from ..errors import ConfigError
from ..log import logger
from .checkpoint import file_sha256
from .frames import ARCHITECTURES, Preprocessing

if TYPE_CHECKING:
    from .frame_model import FrameModel

Precision = Literal["fp32", "int8"]
PRECISIONS: tuple[Precision, ...] = ("fp32", "int8")
"""Names `ScoringConfig.precision` (and `--precision`) accepts."""
BACKENDS: tuple[str, ...] = ("auto", "torch", "openvino", "onnxruntime")
"""Names `ScoringConfig.backend` (and `--backend`) accepts."""
CPU_ORDER: tuple[str, ...] = ("openvino", "onnxruntime", "torch")
"""The order `auto` tries on the CPU, and the fallback order of a missing backend."""
PACKAGES = {"openvino": "openvino", "onnxruntime": "onnxruntime", "torch": "torch"}
EXPORT_ENV = "SPINEFUSE_EXPORT_CACHE"
OPSET = 17
EXPORT_VERSION = 1
"""Bumped when the export changes: older cached exports are then ignored."""
INPUT_NAME, OUTPUT_NAME = "frames", "logits"
INT8_METHOD = "onnxruntime quantize_static, QDQ, per-channel int8 weights, uint8 activations"
"""How `quantize_frame_model` quantises (recorded in the int8 model's sidecar)."""


def export_root() -> Path:
    """`$SPINEFUSE_EXPORT_CACHE`, else `$XDG_CACHE_HOME/spinefuse/export` (`~/.cache/spinefuse/export`)."""
    if os.environ.get(EXPORT_ENV):
        return Path(os.environ[EXPORT_ENV])
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "spinefuse" / "export"


def available(backend: str) -> bool:
    """Whether the package of `backend` can be imported (without importing it)."""
    return importlib.util.find_spec(PACKAGES[backend]) is not None


@dataclass(frozen=True)
class Choice:
    """The backend that runs, on which device, and why it is not the one asked for (empty when it is)."""

    backend: str
    device: str
    reason: str = ""


def select_backend(requested: str, device: str, architecture: str) -> Choice:
    """Which backend runs for `requested` ('auto' or a name of `BACKENDS`) on `device` (already resolved:
    'cpu', 'cuda', 'cuda:N'). See the module docstring for the order."""
    if requested not in BACKENDS:
        raise ConfigError(f"unknown backend {requested!r} (one of {', '.join(BACKENDS)})")
    if device != "cpu":
        if requested not in ("auto", "torch"):
            raise ConfigError(
                f"backend {requested!r} runs on the CPU only; use --backend torch for device {device!r}"
            )
        return Choice("torch", device)
    if requested == "auto":
        if architecture not in ARCHITECTURES:
            return Choice("torch", device, f"{architecture!r} is not a registered architecture")
        first = next(b for b in CPU_ORDER if available(b))
        return Choice(first, device)
    if available(requested):
        return Choice(requested, device)
    order = CPU_ORDER[CPU_ORDER.index(requested) + 1 :]
    fallback = next(b for b in order if available(b))
    return Choice(
        fallback,
        device,
        f"backend {requested!r} asked for, but the {PACKAGES[requested]!r} package is not installed "
        f"(pip install {PACKAGES[requested]}); using {fallback!r}",
    )


def _weights_key(model: FrameModel) -> str:
    """What the export depends on: the weights (their checkpoint hash, or the tensors of an in-memory model),
    the architecture, the output classes and the export version."""
    digest = hashlib.sha256()
    if model.path is not None and model.weights_sha256:
        digest.update(model.weights_sha256.encode())
    else:
        module = model.network()
        digest.update(f"{type(module).__module__}.{type(module).__qualname__}".encode())
        for name, tensor in module.state_dict().items():
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    digest.update(f"{model.architecture}|{len(model.classes)}|v{EXPORT_VERSION}|opset{OPSET}".encode())
    return digest.hexdigest()[:32]


def export_dir(model: FrameModel, input_size: tuple[int, int], root: Path | None = None) -> Path:
    """The folder of `model`'s exports at `input_size` (height, width) [px] (not created)."""
    root = root if root is not None else export_root()
    return root / f"{_weights_key(model)}-{input_size[0]}x{input_size[1]}"


def _atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """Call `write(tmp)` for a temporary name beside `path`, then rename it to `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.partial")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def export_onnx(model: FrameModel, input_size: tuple[int, int], root: Path | None = None) -> Path:
    """The fp32 ONNX export of `model` at `input_size` [px] (batch dimension free), made once and cached."""
    folder = export_dir(model, input_size, root)
    path = folder / "model.onnx"
    if path.is_file():
        return path
    import warnings

    import torch

    channels = model.preprocessing.channels
    example = torch.zeros((2, channels, *input_size), dtype=torch.float32)

    def write(tmp: Path) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
            torch.onnx.export(
                model.network().eval(),
                (example,),
                str(tmp),
                input_names=[INPUT_NAME],
                output_names=[OUTPUT_NAME],
                dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
                opset_version=OPSET,
                do_constant_folding=True,
                dynamo=False,
            )

    logger.info("exporting %s at %dx%d px to %s", model.architecture, *input_size, path)
    with torch.inference_mode(False), torch.no_grad():
        _atomic_write(path, write)
    meta = {
        "architecture": model.architecture,
        "weights_sha256": model.weights_sha256,
        "input_size": list(input_size),
        "classes": list(model.classes),
        "opset": OPSET,
        "export_version": EXPORT_VERSION,
        "torch": str(torch.__version__),
    }
    _atomic_write(folder / "export.json", lambda tmp: tmp.write_text(json.dumps(meta, indent=2) + "\n"))
    return path


def int8_path(model: FrameModel, input_size: tuple[int, int], root: Path | None = None) -> Path:
    """Where `quantize_frame_model` stores the int8 export (it may not exist)."""
    return export_dir(model, input_size, root) / "model.int8.onnx"


def quantize_frame_model(
    model: FrameModel,
    calibration: Iterable[npt.NDArray[Any]],
    *,
    input_size: tuple[int, int] | None = None,
    root: Path | None = None,
    batch_size: int = 8,
    out: Path | None = None,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Post-training static int8 quantisation (QDQ, per-channel int8 weights, uint8 activations) of the
    export of `model`, calibrated on `calibration` frames (raw images, as the session gives them: they are
    preprocessed like scored frames). Written to `out` (default: `int8_path`, in the export cache), with
    `INT8_METHOD`, the frame count, the calibration batches' SHA-256 and `meta` in a JSON beside it
    (`out.with_suffix('.json')`); replaces earlier files there; returns `out`.
    """
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    size = input_size or model.preprocessing.input_size
    preprocessing = replace(model.preprocessing, input_size=size)
    images = [np.asarray(img) for img in calibration]
    if not images:
        raise ConfigError("int8 calibration needs at least one frame")
    batches = [
        preprocessing.batch_array(images[i : i + batch_size]) for i in range(0, len(images), batch_size)
    ]
    digest = hashlib.sha256()
    for b in batches:
        digest.update(b.tobytes())

    class _Reader(CalibrationDataReader):  # type: ignore[misc]
        def __init__(self) -> None:
            self._it = iter(batches)

        def get_next(self) -> dict[str, Float32Array] | None:
            x = next(self._it, None)
            return None if x is None else {INPUT_NAME: x}

    source = export_onnx(model, size, root)
    out = out if out is not None else int8_path(model, size, root)
    prepared = out.with_name(f".{out.stem}.{os.getpid()}.pre.onnx")
    try:
        quant_pre_process(str(source), str(prepared))
        _atomic_write(
            out,
            lambda tmp: quantize_static(
                str(prepared),
                str(tmp),
                _Reader(),
                quant_format=QuantFormat.QDQ,
                per_channel=True,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
            ),
        )
    finally:
        prepared.unlink(missing_ok=True)
    record = dict(meta or {}) | {
        "calibration_frames": len(images),
        "calibration_sha256": digest.hexdigest(),
        "method": INT8_METHOD,
        "model_sha256": file_sha256(out),
    }
    _atomic_write(out.with_suffix(".json"), lambda tmp: tmp.write_text(json.dumps(record, indent=2) + "\n"))
    return out


def check_int8_model(model: FrameModel, input_size: tuple[int, int]) -> tuple[Path | None, str]:
    """The int8 model attached to `model` (`FrameModel.int8_model`, e.g. a bundle's) if it can run for these
    weights at `input_size` [px]: its path and ''; else None and why not ('' when none is attached). Its
    sidecar (`.json` beside it) must name the SHA-256 of `model`'s fp32 weights and the same input size, and
    the SHA-256 of the int8 file itself where it records one (sidecars before that field lack it)."""
    from ..errors import SpinefuseError
    from ..fsutil import read_json
    from ..schema import require_valid

    path = model.int8_model
    if path is None:
        return None, ""
    sidecar = path.with_suffix(".json")
    try:
        if not path.is_file():
            return None, f"the int8 model {path} is missing"
        doc = read_json(sidecar, what="int8 model sidecar")
        require_valid(doc, "int8", sidecar, "int8 model sidecar")
    except SpinefuseError as exc:
        return None, f"the int8 model {path} cannot be used ({exc})"
    derived_from = doc.get("fp32_weights_sha256")
    if derived_from != model.weights_sha256:
        return None, (
            f"the int8 model {path} was quantised from other weights (sha256 {str(derived_from)[:12]}…, "
            f"the frame CNN's is {model.weights_sha256[:12]}…); quantise again"
        )
    recorded = doc.get("model_sha256")
    if recorded is not None and recorded != file_sha256(path):
        return None, (
            f"the int8 model {path} is not the one its sidecar describes (being quantised again, or changed "
            "since); quantise again"
        )
    size = doc.get("input_size")
    if not isinstance(size, list) or tuple(size) != tuple(input_size):
        return None, (f"the int8 model {path} takes {size} px input, scoring runs at {list(input_size)} px")
    return path, ""


class Runner:
    """A compiled network. `prepare(images)` turns raw frames into the network's input (run ahead in the
    prefetch thread); `run(prepared)` gives N×classes logits as float32 numpy."""

    backend = ""
    device = "cpu"
    precision: Precision = "fp32"
    path: Path | None = None

    def __init__(self, preprocessing: Preprocessing) -> None:
        self.preprocessing = preprocessing

    def prepare(self, images: list[npt.NDArray[Any]]) -> Any:
        """N×C×H×W float32 numpy (`Preprocessing.batch_array`: no torch)."""
        return self.preprocessing.batch_array(images)

    def run(self, prepared: Any) -> Float32Array:
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "device": self.device,
            "precision": self.precision,
            "export": str(self.path) if self.path else None,
        }


class TorchRunner(Runner):
    """The torch module (eager) on the CPU or a CUDA device. On CUDA, frames are stacked raw (uint8) into
    pinned memory ahead, copied asynchronously and resized/normalised on the GPU."""

    backend = "torch"

    def __init__(self, module: Any, device: str, preprocessing: Preprocessing, channels_last: bool) -> None:
        super().__init__(preprocessing)
        self.module, self.device, self.channels_last = module, device, channels_last

    def prepare(self, images: list[npt.NDArray[Any]]) -> Any:
        import torch

        with torch.inference_mode():
            if self.device == "cpu":
                x = self.preprocessing.batch(images)
                return x.contiguous(memory_format=torch.channels_last) if self.channels_last else x
            raw = self.preprocessing.stack_raw(images)
            if raw is None:
                return self.preprocessing.batch(images).pin_memory(), None
            tensor, scale = raw
            return tensor.pin_memory(), scale

    def run(self, prepared: Any) -> Float32Array:
        import torch

        with torch.inference_mode():
            if self.device == "cpu":
                logits = self.module(prepared)
            else:
                x, scale = prepared
                x = x.to(self.device, non_blocking=True)
                if scale is not None:
                    x = self.preprocessing.from_raw(x, scale)
                if self.channels_last:
                    x = x.contiguous(memory_format=torch.channels_last)
                logits = self.module(x)
            return np.asarray(logits.float().cpu().numpy(), dtype=np.float32)


class OnnxRuntimeRunner(Runner):
    """ONNX Runtime's CPU execution provider with `threads` intra-op threads."""

    backend = "onnxruntime"

    def __init__(self, path: Path, preprocessing: Preprocessing, threads: int, precision: Precision) -> None:
        import onnxruntime as ort

        super().__init__(preprocessing)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3
        self._session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        self.precision = precision
        self.path = path

    def run(self, prepared: Any) -> Float32Array:
        out = self._session.run([OUTPUT_NAME], {INPUT_NAME: np.ascontiguousarray(prepared, dtype=np.float32)})
        return np.asarray(out[0], dtype=np.float32)


def import_openvino() -> Any:
    """The `openvino` module, imported with its usage telemetry off unless the user set
    OPENVINO_TELEMETRY_OPTOUT: importing it loads its model-conversion tools, which otherwise send usage
    data to Intel over the network from a thread, and an analysis of a recording must not reach out."""
    os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")
    import openvino

    return openvino


class OpenVinoRunner(Runner):
    """OpenVINO on the CPU with `threads` inference threads; compiled models are cached in `cache_dir`
    (default: beside the model; `make_runner` always gives the export cache's folder of these weights, so a
    bundle's folder is never written to).

    The throughput hint gives each stream a share of the threads, and one request runs on one stream: a
    batch is therefore split over the compiled model's optimal number of requests, run at once (on two
    cores one synchronous request used about one core)."""

    backend = "openvino"

    def __init__(
        self,
        path: Path,
        preprocessing: Preprocessing,
        threads: int,
        precision: Precision,
        cache_dir: Path | None = None,
    ) -> None:
        ov = import_openvino()
        super().__init__(preprocessing)
        core = ov.Core()
        config = {
            "INFERENCE_NUM_THREADS": threads,
            "PERFORMANCE_HINT": "THROUGHPUT",
            "CACHE_DIR": str(cache_dir if cache_dir is not None else path.parent / "openvino-cache"),
        }
        self._compiled = core.compile_model(str(path), "CPU", config)
        self.requests = max(1, int(self._compiled.get_property("OPTIMAL_NUMBER_OF_INFER_REQUESTS")))
        self._queue = ov.AsyncInferQueue(self._compiled, self.requests)
        self._outputs: dict[int, Float32Array] = {}
        self._queue.set_callback(self._collect)
        self.precision = precision
        self.path = path

    def _collect(self, request: Any, chunk: int) -> None:
        self._outputs[chunk] = np.array(request.get_output_tensor(0).data, dtype=np.float32)

    def run(self, prepared: Any) -> Float32Array:
        batch = np.ascontiguousarray(prepared, dtype=np.float32)
        chunks = np.array_split(batch, min(self.requests, len(batch)))
        self._outputs.clear()
        for i, chunk in enumerate(chunks):
            self._queue.start_async({0: chunk}, i)
        self._queue.wait_all()
        return np.concatenate([self._outputs[i] for i in range(len(chunks))])

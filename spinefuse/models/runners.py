"""Where the frame CNN runs: the device, torch's and BLAS's threads, and the runner of the chosen backend.

`make_runner` picks the backend `models.backends` selects for the device (torch on a CUDA GPU; OpenVINO, else
ONNX Runtime, else torch on the CPU), with the int8 model where one matches the weights, and says why what
runs differs from what was asked for. torch is imported only where it is needed.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..log import logger
from . import SHIPPED_BUNDLE
from .backends import (
    OnnxRuntimeRunner,
    OpenVinoRunner,
    Runner,
    TorchRunner,
    check_int8_model,
    export_dir,
    export_onnx,
    int8_path,
    select_backend,
)
from .frame_model import FrameModel
from .frames import Preprocessing
from .scoring_config import ScoringConfig

NVIDIA_DRIVER = Path("/proc/driver/nvidia/version")
"""Present where an NVIDIA kernel driver is loaded (Linux)."""


def cuda_may_be_present() -> bool:
    """Whether a CUDA GPU could be here, without importing torch: an NVIDIA driver is loaded
    (`NVIDIA_DRIVER`) or the CUDA driver library (libcuda) can be found."""
    return NVIDIA_DRIVER.exists() or _libcuda_found()


@cache
def _libcuda_found() -> bool:
    """Whether libcuda can be found; looked up once per process (`find_library` runs `ldconfig`, ~15 ms,
    and every scorer resolves its device)."""
    import ctypes.util

    return ctypes.util.find_library("cuda") is not None


def resolve_device(device: str) -> str:
    """'auto' → 'cuda' when torch sees a GPU, else 'cpu' (torch is imported only when `cuda_may_be_present`);
    other names are checked and returned."""
    if device == "auto":
        if not cuda_may_be_present():
            return "cpu"
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu":
        return device
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"device {device!r} asked for, but torch sees no CUDA GPU")
        return device
    raise ConfigError(f"unknown device {device!r} (auto, cpu, cuda, cuda:N)")


def _prepared_module(model: FrameModel, device: str, optimize: bool) -> Any:
    """The network to run on `device`: the model's own module, or an optimised copy (cached per model)."""
    key = (device, optimize)
    if key in model._prepared:
        return model._prepared[key]
    import torch

    module = original = model.network()
    if optimize:
        try:
            from torch.fx.experimental.optimization import fuse

            module = fuse(module)  # a copy with conv → batch-norm pairs folded (eval semantics)
        except Exception as exc:  # untraceable modules score unfused
            logger.debug("batch-norm folding skipped for %s: %s", model.architecture, exc)
        module = module.to(memory_format=torch.channels_last) if module is not original else module
    if device != "cpu":
        module = (module if module is not original else _copy(module)).to(device)
    module.eval()
    model._prepared[key] = module
    return module


def _copy(module: Any) -> Any:
    import copy

    return copy.deepcopy(module)


@contextmanager
def torch_threads(threads: int | None, *, restore: bool = True) -> Iterator[None]:
    """Torch intra-op threads set to `threads` inside (restored afterwards when `restore`); nothing when
    `threads` is None or torch is not imported (the network runs on another backend, and torch is not
    loaded for this)."""
    if threads is None or "torch" not in sys.modules:
        yield
        return
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        if restore:
            torch.set_num_threads(previous)


@contextmanager
def one_blas_thread(enabled: bool) -> Iterator[None]:
    """numpy's BLAS limited to one thread inside, when `enabled`: while OpenVINO or ONNX Runtime run the
    network on every core, the numpy preprocessing's BLAS threads only compete with it (idle OpenBLAS
    threads spin). Measured at 224 px with OpenVINO int8: frame scoring 8.2 → 7.5 s for a 60-s session
    (benchmarks/README.md). Nothing without threadpoolctl."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        enabled = False
    if not enabled:
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _int8_choice(
    model: FrameModel, preprocessing: Preprocessing, root: Path | None, reasons: list[str]
) -> tuple[Path, str] | None:
    """The int8 model to run: the model's own (a bundle's) when it matches these weights, else the export
    cache's; None (fp32 runs) when there is neither. Why the first choices were passed over goes to
    `reasons`."""
    attached, why = check_int8_model(model, preprocessing.input_size)
    if attached is not None:
        return attached, "int8"
    if why:
        reasons.append(why)
    cached = int8_path(model, preprocessing.input_size, root)
    if cached.is_file():
        if why:
            reasons.append(f"using the export cache's int8 model {cached}")
        return cached, "int8"
    bundle_has = "the bundle's cannot be used" if model.int8_model else "none in the bundle"
    folder = model.path.parent if model.path is not None else "BUNDLE"
    how = f"`spinefuse train quantize {folder} --calibration RECORDING`"
    if model.path is not None and model.path.parent.resolve() == SHIPPED_BUNDLE:
        how = f"a copy of the shipped bundle (cp -r {folder} MODELS), `spinefuse train quantize MODELS "
        how += "--calibration RECORDING`, then --models MODELS"
    reasons.append(
        f"no int8 model of these weights ({bundle_has}, none cached at {cached}); running fp32 (make one "
        f"with {how})"
    )
    return None


def make_runner(model: FrameModel, config: ScoringConfig, preprocessing: Preprocessing) -> tuple[Runner, str]:
    """The runner `config` asks for on this machine, and why it differs from the request ('' if not)."""
    device = resolve_device(config.device)
    choice = select_backend(config.backend, device, model.architecture)
    reasons = [choice.reason] if choice.reason else []
    if choice.backend in ("openvino", "onnxruntime"):
        root = Path(config.export_root) if config.export_root else None
        try:
            path, precision = export_onnx(model, preprocessing.input_size, root), "fp32"
            if config.precision == "int8":
                path, precision = _int8_choice(model, preprocessing, root, reasons) or (path, precision)
            runner: Runner
            if choice.backend == "openvino":
                cache = export_dir(model, preprocessing.input_size, root) / "openvino-cache"
                runner = OpenVinoRunner(path, preprocessing, config.threads, precision, cache)  # type: ignore[arg-type]
            else:
                runner = OnnxRuntimeRunner(path, preprocessing, config.threads, precision)  # type: ignore[arg-type]
            return runner, "; ".join(reasons)
        except Exception as exc:  # export or compilation failed: torch runs the module itself
            reasons.append(
                f"backend {choice.backend!r} could not run {model.architecture} ({exc}); using torch"
            )
    elif config.precision == "int8":
        reasons.append("int8 runs with openvino or onnxruntime only; running torch fp32")
    module = _prepared_module(model, device, config.optimize)
    if device != "cpu":
        import torch

        torch.backends.cudnn.benchmark = True  # fixed input size: let cuDNN pick its fastest kernels
    return TorchRunner(module, device, preprocessing, config.optimize), "; ".join(reasons)

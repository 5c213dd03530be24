"""Loading a trained frame CNN: its safetensors weights and JSON sidecar, never a pickle.

`load_frame_model` rebuilds the architecture named in a checkpoint's sidecar and loads its safetensors
weights (nothing is ever unpickled); torch is imported only once the network is built.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .backends import export_dir
from .checkpoint import FrameSidecar, file_sha256, load_state, sidecar_of
from .frame_model import VERTEBRA, FrameModel
from .frames import architecture, build_frame_model

_PICKLE_SUFFIXES = (".pt", ".pth", ".ckpt", ".pkl", ".pickle", ".bin", ".tar")


def _refuse_pickle(path: Path) -> None:
    suffix = path.suffix.lower()
    if suffix in _PICKLE_SUFFIXES:
        raise ConfigError(
            f"{path}: a pickle-based PyTorch checkpoint ({suffix}); spinefuse never unpickles model files "
            "(unpickling runs arbitrary code). Give a safetensors checkpoint with its JSON sidecar "
            "(model.safetensors + model.json, as spinefuse's training writes)"
        )
    weights = path.with_suffix(".safetensors")
    if weights.is_file():
        with weights.open("rb") as f:
            head = f.read(9)
        if head[:2] == b"PK" or head[:1] == b"\x80" or (len(head) == 9 and head[8:9] != b"{"):
            raise ConfigError(
                f"{weights}: not a safetensors file (it looks like a pickle or zip archive, e.g. a renamed "
                "torch.save file); spinefuse never unpickles model files"
            )


def load_frame_model(path: str | Path, *, positive_class: str = VERTEBRA) -> FrameModel:
    """Load a frame classifier from `path` (.safetensors, its .json sidecar, or the stem of both).

    The sidecar names the architecture, classes and preprocessing; the weights must match its hash.
    `positive_class` (one of the sidecar's classes) is the class `score_frames` gives the probability of.
    Pickle-based files (.pt, .pth, ...) are refused with a `ConfigError`.
    """
    path = Path(path)
    _refuse_pickle(path)
    weights = path.with_suffix(".safetensors")
    state, doc = load_state(weights, framework="numpy")  # torch only once the network is built
    sidecar = FrameSidecar.from_dict(doc, sidecar_of(weights))  # architecture, preprocessing: schema-checked
    classes = sidecar.class_names
    if positive_class not in classes:
        raise ConfigError(
            f"{weights}: the sidecar's classes {list(classes)} have no {positive_class!r} class"
        )
    preprocessing = sidecar.preprocessing
    arch = architecture(sidecar.architecture)

    def build() -> Any:
        import torch

        module = build_frame_model(arch.name, mode="random", num_classes=len(classes))
        try:
            module.load_state_dict({k: torch.from_numpy(v) for k, v in state.items()}, strict=True)
        except RuntimeError as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ConfigError(
                f"{weights}: the weights do not fit a {arch.name} with {len(classes)} classes ({first})"
            ) from exc
        return module.eval()

    sha = sidecar.weights_sha256 or file_sha256(weights)
    model = FrameModel(
        None, preprocessing, arch.name, classes, sidecar, sha, weights, positive_class, loader=build
    )
    if not (export_dir(model, preprocessing.input_size) / "model.onnx").is_file():
        # no export of these weights yet: build now, so that weights that do not fit fail at loading
        model = replace(model, module=build(), loader=None)
    return model

"""Per-frame CNNs that tell a vertebra frame from an intervertebral-gap frame.

A registry of the paper's three torchvision architectures (ResNet18, DenseNet121, VGG11-bn), two compact
ones small enough to ship inside the package (torchvision's MobileNetV3-Small, and `small_resnet`: a
four-stage ResNet with one basic block per stage and 16/32/64/128 channels), each with a 2-class head,
and the preprocessing that travels with their weights: B-mode frames (H×W, grayscale) are resized to the
input size, scaled to [0, 1], replicated to three channels and normalised with the ImageNet
statistics (what the ImageNet-initialised backbones expect), or, where the weights were trained so
(`Preprocessing.standardise`), each frame brought to zero mean and unit standard deviation instead: what a
network sees then does not depend on the scanner's gain or dynamic range.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import numpy.typing as npt

from ..arrays import Float32Array
from ..config import Config
from ..errors import ConfigError
from .resize import resize_bilinear

CLASSES: tuple[str, ...] = ("gap", "vertebra")
"""Output classes, in order: index 1 is the vertebra probability."""
TrainingMode = Literal["finetune", "last-layer", "random"]
TRAINING_MODES: tuple[TrainingMode, ...] = ("finetune", "last-layer", "random")
"""The paper's modes: ImageNet init + fine-tune all layers; ImageNet init + last layer only; random init."""
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
STANDARDISE_FLOOR = 1e-3
"""Least standard deviation a standardised frame is divided by (a blank frame stays blank, not noise)."""
RESIZE_CHUNK_BYTES = 1 << 20
"""At most this many bytes of float32 frames (but at least one frame) are stacked for one call of
`resize_bilinear`."""


@dataclass(frozen=True)
class Preprocessing(Config):
    """How frames become network input; stored in every checkpoint's sidecar (tuples as lists), and part
    of a bundle's fingerprint (`fusion.bundle.models_sha256`): `standardise` is written only when set, so
    the bundles made before it keep theirs."""

    DICT_LISTS: ClassVar[bool] = True
    DICT_OMIT_DEFAULT: ClassVar[tuple[str, ...]] = ("standardise",)

    input_size: tuple[int, int] = (224, 224)
    """(height, width) [px] the frames are resized to."""
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    channels: int = 3
    """Grayscale frames are replicated to this many channels."""
    standardise: bool = False
    """Each resized frame to zero mean and unit standard deviation (over its pixels) in place of the
    ImageNet statistics; False for weights trained before it existed."""

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> Preprocessing:
        return cls(
            input_size=(int(doc["input_size"][0]), int(doc["input_size"][1])),
            mean=(float(doc["mean"][0]), float(doc["mean"][1]), float(doc["mean"][2])),
            std=(float(doc["std"][0]), float(doc["std"][1]), float(doc["std"][2])),
            channels=int(doc.get("channels", 3)),
            standardise=bool(doc.get("standardise", False)),
        )

    def batch(self, images: list[npt.NDArray[Any]]) -> Any:
        """A float32 tensor N×C×H×W from frames (H×W grayscale uint8/uint16, or H×W×3 RGB), on the CPU."""
        return self.normalise(self.resized(images))

    def resized(self, images: list[npt.NDArray[Any]]) -> Any:
        """The frames grayscale in [0, 1] at the input size, not yet normalised: a float32 tensor N×1×H×W
        (what training augments before `normalise`)."""
        import torch

        gray = [to_gray(img) for img in images]
        tensors = []
        for shape in {g.shape for g in gray}:  # frames of a stream share a shape; handle mixed ones too
            idx = [i for i, g in enumerate(gray) if g.shape == shape]
            stacked = torch.from_numpy(np.stack([gray[i] for i in idx]))[:, None]
            tensors.append((idx, self._resize(stacked)))
        out = torch.empty((len(images), 1, *self.input_size), dtype=torch.float32)
        for idx, t in tensors:
            out[idx] = t
        return out

    def batch_array(self, images: list[npt.NDArray[Any]]) -> Float32Array:
        """`batch` in numpy (no torch): a float32 array N×C×H×W equal to `batch`'s tensor to float32
        rounding (`models.resize`: the same bilinear and antialias rule)."""
        out = np.empty((len(images), *self.input_size), dtype=np.float32)
        shapes = [np.shape(img)[:2] for img in images]
        for shape in set(shapes):  # frames of a stream share a shape; handle mixed ones too
            idx = [i for i, s in enumerate(shapes) if s == shape]
            # a few frames at a time (one at 800×600), while their float32 copy is in cache: a whole batch
            # of large frames (61 MB at 32 × 800×600) was a fresh allocation each time and cost more than
            # the resizing; the outputs differ from a whole batch's in float32 rounding at most
            step = max(1, RESIZE_CHUNK_BYTES // (4 * shape[0] * shape[1]))
            for k in range(0, len(idx), step):
                part = idx[k : k + step]
                stacked = np.stack([to_gray(images[i]) for i in part])
                out[part] = resize_bilinear(stacked, self.input_size, antialias=self.antialias(shape[0]))
        k = self.channels
        if self.standardise:
            mu = out.mean(axis=(1, 2), keepdims=True)
            sd = out.std(axis=(1, 2), keepdims=True)
            z = (out - mu) / np.maximum(sd, np.float32(STANDARDISE_FLOOR))
            return np.ascontiguousarray(np.broadcast_to(z[:, None], (len(out), k, *self.input_size)))
        mean = np.asarray(self.mean[:k], dtype=np.float32).reshape(1, -1, 1, 1)
        std = np.asarray(self.std[:k], dtype=np.float32).reshape(1, -1, 1, 1)
        return np.asarray((out[:, None] - mean) / std, dtype=np.float32)

    def stack_raw(self, images: list[npt.NDArray[Any]]) -> tuple[Any, float] | None:
        """The frames as one N×1×H×W integer tensor (not yet float) and the scale of their dtype, for
        preprocessing on a GPU with `from_raw`; None unless all are grayscale uint8/uint16 of one shape."""
        import torch

        arrays = [np.asarray(img) for img in images]
        first = arrays[0]
        if first.dtype not in (np.uint8, np.uint16) or first.ndim != 2:
            return None
        if any(a.shape != first.shape or a.dtype != first.dtype for a in arrays):
            return None
        stacked = np.stack(arrays)
        scale = 65535.0 if stacked.dtype == np.uint16 else 255.0
        if stacked.dtype == np.uint16:  # torch has no uint16 arithmetic on every device
            stacked = stacked.astype(np.int32)
        return torch.from_numpy(stacked)[:, None], scale

    def from_raw(self, raw: Any, scale: float) -> Any:
        """`batch`'s output from `stack_raw`'s tensor (on any device): scaled by 1/`scale`, resized,
        normalised; equal to `batch` to float32 rounding."""
        return self.normalise(self._resize(raw.float() / scale))

    def _resize(self, stacked: Any) -> Any:
        import torch.nn.functional as F  # noqa: N812

        return F.interpolate(
            stacked,
            size=self.input_size,
            mode="bilinear",
            align_corners=False,
            antialias=self.antialias(stacked.shape[-2]),
        )

    def antialias(self, height: int) -> bool:
        """Whether frames `height` px high are resized with antialias: when they are downscaled in height."""
        return height > self.input_size[0]

    def normalise(self, x: Any) -> Any:
        """N×1×H×W in [0, 1] to the network's N×C×H×W input."""
        import torch

        if self.standardise:
            mu = x.mean(dim=(2, 3), keepdim=True)
            sd = x.std(dim=(2, 3), keepdim=True, correction=0).clamp_min(STANDARDISE_FLOOR)
            return ((x - mu) / sd).expand(-1, self.channels, -1, -1)
        x = x.expand(-1, self.channels, -1, -1)
        k = self.channels
        mean = torch.tensor(self.mean[:k], dtype=torch.float32, device=x.device).view(1, -1, 1, 1)
        std = torch.tensor(self.std[:k], dtype=torch.float32, device=x.device).view(1, -1, 1, 1)
        return (x - mean) / std


def to_gray(image: npt.NDArray[Any]) -> Float32Array:
    """A frame as float32 in [0, 1], one channel."""
    img = np.asarray(image)
    scale = 65535.0 if img.dtype == np.uint16 else 255.0 if img.dtype == np.uint8 else 1.0
    if img.ndim == 3:
        img = img[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    return np.ascontiguousarray(img, dtype=np.float32) / np.float32(scale)


@dataclass(frozen=True)
class Architecture:
    """A registered backbone: its torchvision builder name (or a builder of our own) and how to reach its
    classification layer."""

    name: str
    builder: str
    head: Callable[[Any], Any]
    replace_head: Callable[[Any, int], None]
    aliases: tuple[str, ...] = field(default_factory=tuple)
    build: Callable[[], Any] | None = None
    """Builds the randomly initialised network when torchvision has no builder of this name."""
    imagenet: bool = True
    """Whether ImageNet weights exist for it (the 'finetune' and 'last-layer' modes need them)."""


def _resnet_head(model: Any) -> Any:
    return model.fc


def _resnet_replace(model: Any, n: int) -> None:
    import torch.nn as nn

    model.fc = nn.Linear(model.fc.in_features, n)


def _densenet_head(model: Any) -> Any:
    return model.classifier


def _densenet_replace(model: Any, n: int) -> None:
    import torch.nn as nn

    model.classifier = nn.Linear(model.classifier.in_features, n)


def _vgg_head(model: Any) -> Any:
    return model.classifier[-1]


def _vgg_replace(model: Any, n: int) -> None:
    import torch.nn as nn

    model.classifier[-1] = nn.Linear(model.classifier[-1].in_features, n)


SMALL_RESNET_WIDTHS = (16, 32, 64, 128)
"""Channels of the four stages of `small_resnet` (ResNet18 has 64, 128, 256, 512 and two blocks a stage)."""


def build_small_resnet(widths: tuple[int, ...] = SMALL_RESNET_WIDTHS) -> Any:
    """A ResNet (He et al., CVPR 2016) cut down for 2-class grayscale frames of 48–128 px: a 3×3 stem,
    one basic block per stage (stride 2 from the second stage on), global average pooling and a linear
    head `fc`. About 0.31 M parameters with a 2-class head (1.2 MB in float32) against ResNet18's 11.2 M."""
    import torch.nn as nn
    from torchvision.models.resnet import BasicBlock

    layers: list[Any] = [
        nn.Conv2d(3, widths[0], 3, stride=2, padding=1, bias=False),
        nn.BatchNorm2d(widths[0]),
        nn.ReLU(inplace=True),
    ]
    channels = widths[0]
    for k, width in enumerate(widths):
        stride = 1 if k == 0 else 2
        down = None
        if stride != 1 or channels != width:
            down = nn.Sequential(
                nn.Conv2d(channels, width, 1, stride=stride, bias=False), nn.BatchNorm2d(width)
            )
        layers.append(BasicBlock(channels, width, stride=stride, downsample=down))
        channels = width
    model = nn.Sequential()
    model.add_module("features", nn.Sequential(*layers))
    model.add_module("pool", nn.AdaptiveAvgPool2d(1))
    model.add_module("flatten", nn.Flatten())
    model.add_module("fc", nn.Linear(channels, 1000))
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
    return model


def _mobilenet_head(model: Any) -> Any:
    return model.classifier[-1]


def _mobilenet_replace(model: Any, n: int) -> None:
    import torch.nn as nn

    model.classifier[-1] = nn.Linear(model.classifier[-1].in_features, n)


ARCHITECTURES: dict[str, Architecture] = {
    a.name: a
    for a in (
        Architecture("resnet18", "resnet18", _resnet_head, _resnet_replace),
        Architecture("densenet121", "densenet121", _densenet_head, _densenet_replace),
        Architecture("vgg11_bn", "vgg11_bn", _vgg_head, _vgg_replace, ("vgg11-bn",)),
        Architecture(
            "mobilenet_v3_small", "mobilenet_v3_small", _mobilenet_head, _mobilenet_replace, ("mobilenet",)
        ),
        Architecture(
            "small_resnet",
            "small_resnet",
            _resnet_head,
            _resnet_replace,
            ("small-resnet",),
            build=build_small_resnet,
            imagenet=False,
        ),
    )
}


def architecture(name: str) -> Architecture:
    """Look up an architecture by name (or alias); the error lists what exists."""
    key = name.lower().replace("-", "_")
    for arch in ARCHITECTURES.values():
        if key == arch.name or name.lower() in arch.aliases:
            return arch
    raise ConfigError(f"unknown architecture {name!r} (one of {', '.join(ARCHITECTURES)})")


def imagenet_state_dict(arch: Architecture, source: str | Path) -> dict[str, Any]:
    """ImageNet weights for `arch` from a local file (.safetensors, or a .pth state dict read with
    weights_only) or, when `source` is 'download', torchvision's download (needs a network)."""
    import torch

    if str(source) == "download":
        from torchvision.models import get_model_weights

        weights = get_model_weights(arch.builder).DEFAULT
        try:
            state: dict[str, Any] = weights.get_state_dict(progress=False, check_hash=True)
        except Exception as exc:  # URLError, socket errors, hash mismatch: all mean "not available"
            raise ConfigError(
                f"ImageNet weights for {arch.name} could not be downloaded ({exc}); give a local file with "
                f"--imagenet-weights PATH (a .safetensors or .pth state dict of torchvision's "
                f"{arch.builder}), or train with --mode random"
            ) from exc
        return state
    path = Path(source)
    if not path.is_file():
        raise ConfigError(
            f"ImageNet weights file {path} not found; give a local .safetensors/.pth state dict of "
            f"torchvision's {arch.builder}, or 'download' to fetch torchvision's weights when online"
        )
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            return dict(load_file(str(path)))
        loaded = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a corrupt or foreign file
        raise ConfigError(f"{path}: not a readable state dict ({exc})") from exc
    if not isinstance(loaded, dict):
        raise ConfigError(f"{path}: expected a state dict, found {type(loaded).__name__}")
    return loaded


def _legacy_densenet_keys(state: dict[str, Any]) -> dict[str, Any]:
    """torchvision's published DenseNet weights name layers 'norm.1'; the module calls them 'norm1'."""
    import re

    pattern = re.compile(
        r"^(.*denselayer\d+\.(?:norm|relu|conv))\.((?:[12])\.(?:weight|bias|running_mean|running_var))$"
    )
    out = {}
    for key, value in state.items():
        match = pattern.match(key)
        out[match.group(1) + match.group(2) if match else key] = value
    return out


def build_frame_model(
    name: str,
    *,
    mode: TrainingMode = "random",
    imagenet: str | Path | None = None,
    num_classes: int = len(CLASSES),
) -> Any:
    """A backbone with a `num_classes` head, initialised for a training `mode`.

    'random': random init, all layers train. 'finetune' and 'last-layer': ImageNet init from `imagenet`
    (a file or 'download'); 'last-layer' freezes everything but the new head.
    """
    import torchvision

    if mode not in TRAINING_MODES:
        raise ConfigError(f"unknown training mode {mode!r} (one of {', '.join(TRAINING_MODES)})")
    arch = architecture(name)
    if arch.build is not None:
        model = arch.build()
    else:
        model = getattr(torchvision.models, arch.builder)(weights=None)
    if mode != "random":
        if not arch.imagenet:
            raise ConfigError(f"{arch.name} has no ImageNet weights: train it with mode 'random'")
        if imagenet is None:
            raise ConfigError(
                f"mode {mode!r} starts from ImageNet weights: give --imagenet-weights PATH (a local "
                "state dict file) or --imagenet-weights download (torchvision's download, needs a network)"
            )
        state = _legacy_densenet_keys(imagenet_state_dict(arch, imagenet))
        try:
            model.load_state_dict(state)
        except RuntimeError as exc:
            raise ConfigError(
                f"the ImageNet weights {imagenet} do not fit {arch.name} (give a state dict of torchvision's "
                f"{arch.builder}): {str(exc).splitlines()[0]}"
            ) from None
    arch.replace_head(model, num_classes)
    if mode == "last-layer":
        for p in model.parameters():
            p.requires_grad_(False)
        for p in arch.head(model).parameters():
            p.requires_grad_(True)
    return model

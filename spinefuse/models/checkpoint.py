"""Model checkpoints: weights as safetensors, everything else in a JSON sidecar beside them.

`model.safetensors` + `model.json` (architecture, classes, preprocessing, training data, metrics,
software version). Loading never unpickles anything: safetensors holds tensors only.

A sidecar follows data_schema/checkpoint_sidecar.schema.json (checked on every read: a sidecar that does
not raises `DocumentError` naming it). Its typed forms, by `kind`: `FrameSidecar` (frame and facet
classifiers), `LocaliserSidecar` (level localisers), `TrainingStateSidecar` (a run's resume state); each
`from_dict` / `to_dict` pair gives back the keys it read (optional keys that were absent stay absent;
keys it does not name travel in `extra`).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from .. import __version__
from ..errors import ConfigError
from ..fsutil import read_json, temp_sibling, write_json
from ..schema import require_valid
from .frames import CLASSES, Preprocessing

SIDECAR_SUFFIX = ".json"


def sidecar_of(weights: Path) -> Path:
    return weights.with_suffix(SIDECAR_SUFFIX)


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file (what reports record as the model hash)."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_checkpoint(path: str | Path, model: Any, sidecar: dict[str, Any]) -> Path:
    """Write a model's weights to `path` (.safetensors) and its sidecar, atomically; returns that path."""
    return save_tensors(path, model.state_dict(), sidecar)


def save_tensors(path: str | Path, tensors: dict[str, Any], sidecar: dict[str, Any]) -> Path:
    """Write named tensors to `path` (.safetensors) and the sidecar beside it, atomically."""
    from safetensors.torch import save_file

    weights = Path(path).with_suffix(".safetensors")
    weights.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    tmp = temp_sibling(weights)
    try:
        save_file(state, str(tmp), metadata={"format": "pt", "spinefuse": __version__})
        doc = dict(sidecar) | {"software": {"spinefuse": __version__}, "weights_sha256": file_sha256(tmp)}
        os.replace(tmp, weights)
    finally:
        tmp.unlink(missing_ok=True)
    write_json(sidecar_of(weights), doc, sort_keys=True, default=str)  # names the weights by their hash
    return weights


def read_sidecar(path: str | Path, *, kind: str | None = None) -> dict[str, Any]:
    """The sidecar of the checkpoint `path` as read, checked against its schema (`DocumentError` naming
    the sidecar when it is missing, unreadable or invalid). With `kind`, a sidecar of another kind is
    refused first (`ConfigError`: the wrong file, not a broken one)."""
    weights = Path(path).with_suffix(".safetensors")
    side = sidecar_of(weights)
    doc: dict[str, Any] = read_json(side, what="checkpoint sidecar")
    if kind is not None and doc.get("kind") != kind:
        raise ConfigError(f"{weights}: not a {kind} checkpoint (kind {doc.get('kind')!r})")
    require_valid(doc, "sidecar", side, "checkpoint sidecar")
    return doc


_COMMON = ("kind", "software", "weights_sha256")


def _split(doc: Mapping[str, Any], named: tuple[str, ...]) -> dict[str, Any]:
    """The keys of `doc` that a typed sidecar does not name."""
    return {k: v for k, v in doc.items() if k not in named}


def _present(pairs: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in pairs.items() if v is not None}


@dataclass(frozen=True, kw_only=True)
class _Sidecar:
    """What every sidecar carries besides its kind's fields: the software that wrote it, the weights' hash
    (both added by `save_tensors`) and the keys its kind does not name (`extra`)."""

    software: Mapping[str, str] | None = None
    weights_sha256: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    NAMED: ClassVar[tuple[str, ...]] = _COMMON
    """The keys the typed form names; the others go to `extra`."""

    @classmethod
    def _common(cls, doc: Mapping[str, Any], source: str | Path) -> dict[str, Any]:
        """Check `doc` against the schema; the keyword arguments of the common fields."""
        require_valid(dict(doc), "sidecar", source, "checkpoint sidecar")
        return {
            "software": doc.get("software"),
            "weights_sha256": doc.get("weights_sha256"),
            "extra": _split(doc, cls.NAMED),
        }

    def _tail(self) -> dict[str, Any]:
        """`extra`, then software and weights_sha256 when present (to end `to_dict`)."""
        software = None if self.software is None else dict(self.software)
        return dict(self.extra) | _present({"software": software, "weights_sha256": self.weights_sha256})


@dataclass(frozen=True)
class FrameSidecar(_Sidecar):
    """The sidecar of a frame classifier ('frame-classifier', or 'facet-classifier' for the facet CNN):
    what `models.loading.load_frame_model` needs to rebuild and feed the network."""

    architecture: str
    preprocessing: Preprocessing
    classes: tuple[str, ...] | None = None
    """The output classes in order; None: not recorded (the frame CNN's `models.frames.CLASSES`)."""
    kind: str | None = "frame-classifier"
    """None for the first checkpoints, which had no kind (they are frame classifiers)."""
    positive_class: str | None = None
    """The class whose probability is scored, when the sidecar names one (the facet CNN: 'facet')."""
    training: Mapping[str, Any] = field(default_factory=dict)
    metrics: Mapping[str, Any] = field(default_factory=dict)

    @property
    def class_names(self) -> tuple[str, ...]:
        """The output classes: as recorded, else the frame CNN's ('gap', 'vertebra')."""
        return CLASSES if self.classes is None else self.classes

    NAMED: ClassVar[tuple[str, ...]] = (
        *_COMMON,
        "architecture",
        "preprocessing",
        "classes",
        "positive_class",
        "training",
        "metrics",
    )

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str | Path = "sidecar") -> FrameSidecar:
        """From a sidecar's JSON (checked against the schema; `source` names it in errors)."""
        common = cls._common(doc, source)
        return cls(
            architecture=str(doc["architecture"]),
            preprocessing=Preprocessing.from_dict(dict(doc["preprocessing"])),
            classes=None if doc.get("classes") is None else tuple(str(c) for c in doc["classes"]),
            kind=doc.get("kind"),
            positive_class=doc.get("positive_class"),
            training=dict(doc.get("training") or {}),
            metrics=dict(doc.get("metrics") or {}),
            **common,
        )

    def to_dict(self) -> dict[str, Any]:
        out = _present(
            {
                "kind": self.kind,
                "architecture": self.architecture,
                "classes": None if self.classes is None else list(self.classes),
                "positive_class": self.positive_class,
            }
        )
        out["preprocessing"] = self.preprocessing.to_dict()
        out |= {k: dict(v) for k, v in (("training", self.training), ("metrics", self.metrics)) if v}
        return out | self._tail()


@dataclass(frozen=True)
class Calibration:
    """A localiser's confidence calibration (temperature scaling on the validation sequences)."""

    temperature: float | None
    """The fitted temperature (> 0); None: not fitted."""
    extra: Mapping[str, Any] = field(default_factory=dict)
    """How it was fitted: method, samples, validation NLL before and after, sequences."""

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> Calibration:
        value = doc.get("temperature")
        return cls(None if value is None else float(value), _split(doc, ("temperature",)))

    def to_dict(self) -> dict[str, Any]:
        return dict(self.extra) | {"temperature": self.temperature}


@dataclass(frozen=True)
class LocaliserSidecar(_Sidecar):
    """The sidecar of a level localiser ('level-localiser', written by `train.fusion`): its network,
    variant, the signal settings it was trained with and what it learned besides the weights."""

    variant: str
    network: Mapping[str, int | float]
    """`models.mstcn.MSTCNConfig` as a dict."""
    kind: str = "level-localiser"
    architecture: str | None = None
    inputs: tuple[str, ...] | None = None
    class_scheme: str | None = None
    signals: Mapping[str, Any] | None = None
    """`signals.settings.SignalSettings.to_dict()` of its training; None: not recorded."""
    durations: Mapping[str, Any] | None = None
    """`fusion.decode.Durations.to_dict()` learned from the training labels; None: not recorded."""
    class_priors: tuple[float, ...] | None = None
    calibration: Calibration | None = None
    training: Mapping[str, Any] = field(default_factory=dict)
    metrics: Mapping[str, Any] = field(default_factory=dict)

    NAMED: ClassVar[tuple[str, ...]] = (
        *_COMMON,
        "variant",
        "network",
        "architecture",
        "inputs",
        "class_scheme",
        "signals",
        "durations",
        "class_priors",
        "calibration",
        "training",
        "metrics",
    )

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str | Path = "sidecar") -> LocaliserSidecar:
        """From a sidecar's JSON (checked against the schema; `source` names it in errors)."""
        common = cls._common(doc, source)
        priors, inputs, cal = doc.get("class_priors"), doc.get("inputs"), doc.get("calibration")
        return cls(
            variant=str(doc["variant"]),
            network=dict(doc["network"]),
            kind=str(doc.get("kind", "level-localiser")),
            architecture=doc.get("architecture"),
            inputs=None if inputs is None else tuple(str(i) for i in inputs),
            class_scheme=doc.get("class_scheme"),
            signals=doc.get("signals"),
            durations=doc.get("durations"),
            class_priors=None if priors is None else tuple(float(p) for p in priors),
            calibration=None if cal is None else Calibration.from_dict(cal),
            training=dict(doc.get("training") or {}),
            metrics=dict(doc.get("metrics") or {}),
            **common,
        )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "variant": self.variant, "network": dict(self.network)}
        out |= _present(
            {
                "architecture": self.architecture,
                "inputs": None if self.inputs is None else list(self.inputs),
                "class_scheme": self.class_scheme,
                "signals": None if self.signals is None else dict(self.signals),
                "durations": None if self.durations is None else dict(self.durations),
                "class_priors": None if self.class_priors is None else list(self.class_priors),
                "calibration": None if self.calibration is None else self.calibration.to_dict(),
            }
        )
        out |= {k: dict(v) for k, v in (("training", self.training), ("metrics", self.metrics)) if v}
        return out | self._tail()

    @property
    def epoch(self) -> int | None:
        """The epoch the weights are from (chosen on validation), when recorded."""
        value = self.metrics.get("epoch")
        return int(value) if isinstance(value, int) else None

    @property
    def val_correct_levels(self) -> int | None:
        """Correct levels on the validation sequences at that epoch, when recorded."""
        value = self.metrics.get("val_correct_levels")
        return int(value) if isinstance(value, int) else None

    @property
    def trained_on_simulated(self) -> bool | None:
        """Whether the training sequences were simulated, when recorded."""
        value = self.training.get("simulated")
        return None if value is None else bool(value)


@dataclass(frozen=True)
class TrainingStateSidecar(_Sidecar):
    """The sidecar of a CNN run's resume state ('training-state', `last.safetensors`)."""

    key: str
    """`CNNTrainConfig.key()` of the run."""
    data: str
    """Hash of the run's training and validation subjects."""
    epoch: int
    """Epochs completed."""
    history: tuple[Mapping[str, Any], ...] = ()
    best_epoch: int = 0
    val_accuracy: float | None = None
    """The best validation accuracy so far; None: not recorded."""
    kind: str = "training-state"

    NAMED: ClassVar[tuple[str, ...]] = (
        *_COMMON,
        "key",
        "data",
        "epoch",
        "history",
        "best_epoch",
        "val_accuracy",
    )

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str | Path = "sidecar") -> TrainingStateSidecar:
        """From a sidecar's JSON (checked against the schema; `source` names it in errors)."""
        common = cls._common(doc, source)
        return cls(
            key=str(doc["key"]),
            data=str(doc["data"]),
            epoch=int(doc["epoch"]),
            history=tuple(dict(h) for h in doc.get("history", [])),
            best_epoch=int(doc.get("best_epoch", 0)),
            val_accuracy=None if doc.get("val_accuracy") is None else float(doc["val_accuracy"]),
            **common,
        )

    def to_dict(self) -> dict[str, Any]:
        out = {
            "kind": self.kind,
            "key": self.key,
            "data": self.data,
            "epoch": self.epoch,
            "history": [dict(h) for h in self.history],
            "best_epoch": self.best_epoch,
        } | _present({"val_accuracy": self.val_accuracy})
        return out | self._tail()


def load_state(
    path: str | Path, *, kind: str | None = None, framework: Literal["torch", "numpy"] = "torch"
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Tensors (torch tensors, or numpy arrays with `framework='numpy'`, which imports no torch) and
    sidecar of a checkpoint (of `kind`, when given: `read_sidecar`); the weights' hash must match the
    sidecar's."""
    from safetensors import SafetensorError

    weights = Path(path).with_suffix(".safetensors")
    if not weights.is_file():
        raise ConfigError(f"checkpoint {weights} not found")
    doc = read_sidecar(weights, kind=kind)  # checked against data_schema/checkpoint_sidecar.schema.json
    expected = doc.get("weights_sha256")
    if expected and expected != file_sha256(weights):
        raise ConfigError(f"{weights}: weights do not match the hash in {sidecar_of(weights).name}")
    try:
        if framework == "numpy":
            from safetensors.numpy import load_file as load_numpy

            state: dict[str, Any] = dict(load_numpy(str(weights)))
        else:
            from safetensors.torch import load_file

            state = dict(load_file(str(weights)))
    except (SafetensorError, OSError) as exc:
        raise ConfigError(f"{weights}: not a readable safetensors file ({exc})") from exc
    return state, doc

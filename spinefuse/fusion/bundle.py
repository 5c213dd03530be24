"""A model bundle: the frame CNN and the three level localisers that `analyze` runs together.

A bundle is a folder with `bundle.json` naming its checkpoints (paths relative to the folder), the signal
settings every localiser was trained with, and what the models were trained on:

    bundle.json
    frame_cnn.safetensors (+ .json sidecar)      optional: without it, frames are not scored
    fusion.safetensors, force.safetensors, us.safetensors (+ sidecars)
    frame_cnn.int8.onnx (+ frame_cnn.int8.json)  optional: the frame CNN quantised to int8
                                                 (`spinefuse train quantize`), run by `--precision int8`

Any subset of the three localisers is allowed. `spinefuse train default` writes one.

Which bundle runs when a command is given no `--models` (`find_bundle`), first match wins:

1. `--models DIR`, when given (an error when DIR holds no bundle; nothing else is tried);
2. `$SPINEFUSE_MODELS`, when set and it holds a bundle.json;
3. `$XDG_CACHE_HOME/spinefuse/models` (`~/.cache/spinefuse/models`), where `spinefuse train default`
   writes by default, when it holds a bundle.json;
4. the default bundle shipped inside the package (`spinefuse/models/default_bundle/`, trained by
   `spinefuse train default` on SIMULATED sessions), so that `spinefuse analyze FILE` runs right after
   installation.

Every report records the bundle's folder and which of these it was (`ModelBundle.source`).

`trained_ranges` in bundle.json (optional; `fusion.ranges.TrainedRanges`) records the vertebral period,
scan speed, frame size and scan length its training sessions covered; bundles written before it load
with the ranges unknown.

bundle.json follows data_schema/model_bundle.schema.json; it is read as a `BundleDocument` (its training
record as a `TrainingRecord`), and one that does not follow the schema raises `DocumentError` naming it.
`write_bundle` writes it and `copy_checkpoint` puts a checkpoint with its sidecar into a bundle's folder.

A bundle's fingerprint (`models_sha256` of `ModelBundle.describe()`, `models_document` is what it hashes):
its weights hashes with the architectures, preprocessing and signal settings around them, not its folder,
so a copied bundle keeps it. Cohort caches and results files name bundles by it.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from ..errors import ConfigError, DocumentError
from ..fsutil import read_json, sha256_json, write_json
from ..levels.scheme import TRUSTED_FIRST, Method
from ..log import logger
from ..models import SHIPPED_BUNDLE
from ..schema import require_valid
from ..signals.settings import SignalSettings
from .designs import FusionDesign
from .localiser import Localiser, load_localiser
from .ranges import TrainedRanges

if TYPE_CHECKING:
    from ..models.frame_model import FrameModel

BUNDLE_FILE = "bundle.json"
BUNDLE_KIND = "spinefuse-model-bundle"
MODELS_ENV = "SPINEFUSE_MODELS"
"""Environment variable naming the bundle `analyze` uses when none is given."""


def default_models_dir() -> Path:
    """`$SPINEFUSE_MODELS`, else `$XDG_CACHE_HOME/spinefuse/models` (`~/.cache/spinefuse/models`): where
    `spinefuse train default` writes when given no `--out`."""
    if os.environ.get(MODELS_ENV):
        return Path(os.environ[MODELS_ENV])
    return _cache_dir()


def _cache_dir() -> Path:
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "spinefuse" / "models"


class BundleChoice(NamedTuple):
    """The bundle folder a command will use and why (`find_bundle`)."""

    path: Path
    source: str
    """'--models', '$SPINEFUSE_MODELS', 'user cache' or 'shipped with spinefuse'."""


def find_bundle(models: str | Path | None = None) -> BundleChoice:
    """The bundle to use: `models` when given, else the first of $SPINEFUSE_MODELS, the user cache and the
    shipped bundle that holds a bundle.json (the module docstring gives the order)."""
    if models is not None:
        return BundleChoice(Path(models), "--models")
    env = os.environ.get(MODELS_ENV)
    if env:
        if (Path(env) / BUNDLE_FILE).is_file():
            return BundleChoice(Path(env), f"${MODELS_ENV}")
        logger.warning("$%s is %s, but no %s is there; looking further", MODELS_ENV, env, BUNDLE_FILE)
    cache = _cache_dir()
    if (cache / BUNDLE_FILE).is_file():
        return BundleChoice(cache, "user cache")
    if (SHIPPED_BUNDLE / BUNDLE_FILE).is_file():
        return BundleChoice(SHIPPED_BUNDLE, "shipped with spinefuse")
    raise ConfigError(
        f"no model bundle found (--models not given; none at ${MODELS_ENV}, {cache} or the shipped "
        f"{SHIPPED_BUNDLE}); train one with `spinefuse train default` or pass --models DIR"
    )


def load_default_bundle(models: str | Path | None = None) -> ModelBundle:
    """`load_bundle` of `find_bundle(models)`, recording which bundle it was."""
    choice = find_bundle(models)
    bundle = load_bundle(choice.path, source=choice.source)
    logger.info("models: %s (%s)", bundle.root, choice.source)
    return bundle


@dataclass(frozen=True)
class TrainingRecord:
    """What a bundle's models were trained on (bundle.json `trained_on`): the fields spinefuse reads, typed,
    and the record as its recipe wrote it (`record`: subjects, sessions, held-out scores, ...)."""

    simulated: bool | None = None
    """Whether every training session was simulated; None: not recorded."""
    description: str | None = None
    recipe: Mapping[str, Any] = field(default_factory=dict)
    """The recipe's settings (`train.default.DefaultRecipe.to_dict()` or `train.bundle`'s)."""
    record: Mapping[str, Any] = field(default_factory=dict)
    """The whole record as written (these fields included)."""

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> TrainingRecord:
        simulated, description = doc.get("simulated"), doc.get("description")
        return cls(
            simulated=None if simulated is None else bool(simulated),
            description=None if description is None else str(description),
            recipe=dict(doc.get("recipe") or {}),
            record=dict(doc),
        )

    def to_dict(self) -> dict[str, Any]:
        typed = {"simulated": self.simulated, "description": self.description, "recipe": dict(self.recipe)}
        out = dict(self.record)
        for key, value in typed.items():
            if key in out or (value is not None and value != {}):
                out[key] = value
        return out


@dataclass(frozen=True)
class BundleDocument:
    """bundle.json: the checkpoints of a bundle (paths relative to its folder), the signal settings, the
    training record and the trained ranges; `from_dict` checks data_schema/model_bundle.schema.json."""

    localisers: Mapping[str, str | None]
    """Checkpoint per variant ('force', 'us', 'fusion'); None: the variant is not in the bundle."""
    signals: Mapping[str, Any]
    """`signals.settings.SignalSettings.to_dict()`."""
    frame_cnn: str | None = None
    frame_cnn_int8: str | None = None
    """The frame CNN quantised to int8 (an ONNX file; its JSON sidecar beside it); None: none (every
    bundle written before `spinefuse train quantize` existed)."""
    trained_on: TrainingRecord | None = None
    """None: bundle.json has no training record."""
    created_by: str | None = None
    trained_ranges: Mapping[str, Any] | None = None
    """`fusion.ranges.TrainedRanges.to_dict()`; None: a bundle written before ranges were recorded."""
    fusion_design: Mapping[str, Any] | None = None
    """`fusion.designs.FusionDesign.to_dict()`; None: the paper's early fusion (bundles written before
    designs were chosen on validation)."""
    schema_version: int = 1
    kind: str = BUNDLE_KIND

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str | Path = BUNDLE_FILE) -> BundleDocument:
        """From bundle.json's JSON; `ConfigError` when it is not a bundle's (another `kind`), `DocumentError`
        naming `source` when it does not follow the schema."""
        if doc.get("kind") != BUNDLE_KIND:
            raise ConfigError(f"{source}: not a spinefuse model bundle (kind {BUNDLE_KIND!r} expected)")
        require_valid(dict(doc), "bundle", source, "model bundle description")
        ranges = doc.get("trained_ranges")
        return cls(
            localisers=dict(doc["localisers"]),
            signals=dict(doc["signals"]),
            frame_cnn=doc.get("frame_cnn"),
            frame_cnn_int8=doc.get("frame_cnn_int8"),
            trained_on=None if doc.get("trained_on") is None else TrainingRecord.from_dict(doc["trained_on"]),
            created_by=doc.get("created_by"),
            trained_ranges=None if ranges is None else dict(ranges),
            fusion_design=None if doc.get("fusion_design") is None else dict(doc["fusion_design"]),
            schema_version=int(doc["schema_version"]),
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON of bundle.json (`write_bundle` writes this)."""
        doc: dict[str, Any] = {
            "schema_version": self.schema_version,
            "kind": self.kind,
            "frame_cnn": self.frame_cnn,
            "localisers": dict(self.localisers),
            "signals": dict(self.signals),
        }
        if self.frame_cnn_int8 is not None:
            doc["frame_cnn_int8"] = self.frame_cnn_int8
        if self.trained_on is not None:
            doc["trained_on"] = self.trained_on.to_dict()
        if self.created_by is not None:
            doc["created_by"] = self.created_by
        if self.trained_ranges is not None:
            doc["trained_ranges"] = dict(self.trained_ranges)
        if self.fusion_design is not None:
            doc["fusion_design"] = dict(self.fusion_design)
        return doc

    @property
    def ranges(self) -> TrainedRanges | None:
        """`trained_ranges` parsed; None when not recorded."""
        return None if self.trained_ranges is None else TrainedRanges.from_dict(dict(self.trained_ranges))

    @property
    def design(self) -> FusionDesign:
        """`fusion_design` parsed (`early` when not recorded)."""
        return FusionDesign.from_dict(self.fusion_design)


def bundle_document_path(path: str | Path) -> Path:
    """bundle.json of `path`, a bundle folder or the file itself (a path without a suffix is a folder)."""
    path = Path(path)
    return path / BUNDLE_FILE if path.is_dir() or not path.suffix else path


def existing_bundle_document(path: str | Path, hint: str = "") -> Path:
    """`bundle_document_path(path)`, or `ConfigError` naming the folder when it has no bundle.json (`hint`
    appended to the message)."""
    doc_path = bundle_document_path(path)
    if not doc_path.is_file():
        raise ConfigError(f"{doc_path.parent}: no model bundle here (no {BUNDLE_FILE}){hint}")
    return doc_path


def read_bundle_document(path: str | Path) -> BundleDocument:
    """bundle.json at `path` (a bundle folder or the file): `DocumentError` naming it when missing,
    unreadable or invalid; `ConfigError` when it is not a model bundle's."""
    doc_path = bundle_document_path(path)
    doc = read_json(doc_path, what="model bundle description")
    return BundleDocument.from_dict(doc, doc_path)


@dataclass(frozen=True, eq=False)
class ModelBundle:
    """Loaded models of a bundle and its description."""

    root: Path
    frame_model: FrameModel | None
    localisers: dict[Method, Localiser]
    settings: SignalSettings
    info: BundleDocument
    """bundle.json, typed."""
    source: str = "given"
    """How the bundle was found (`BundleChoice.source`); 'given' when loaded from a path directly."""
    design_localiser: Localiser | None = None
    """The `early-dropout` design's network, when the bundle has one (whichever design it uses)."""

    @property
    def design(self) -> FusionDesign:
        """How the bundle's fusion combines its inputs (bundle.json `fusion_design`)."""
        return self.info.design

    @property
    def trained_on_simulated(self) -> bool | None:
        return None if self.info.trained_on is None else self.info.trained_on.simulated

    @property
    def trained_ranges(self) -> TrainedRanges | None:
        """The conditions the training sessions covered; None for a bundle that does not record them."""
        return self.info.ranges

    def describe(self) -> dict[str, Any]:
        """JSON-ready provenance (paths and hashes, no weights); `frame_cnn_int8` only when it has one."""
        doc: dict[str, Any] = {
            "root": str(self.root),
            "source": self.source,
            "frame_cnn": self.frame_model.describe() if self.frame_model else None,
            "localisers": {v: loc.describe() for v, loc in self.localisers.items()},
            "signals": self.settings.to_dict(),
            "trained_on": None if self.info.trained_on is None else self.info.trained_on.to_dict(),
            "trained_ranges": None if self.info.trained_ranges is None else dict(self.info.trained_ranges),
            "created_by": self.info.created_by,
            "fusion_design": self._design_record(),
        }
        if self.info.frame_cnn_int8:
            doc["frame_cnn_int8"] = _int8_record(self.root / self.info.frame_cnn_int8)
        return doc

    def _design_record(self) -> dict[str, Any]:
        design = self.design
        doc: dict[str, Any] = {
            "name": design.name,
            "weights": list(design.weights),
            "gate": list(design.gate),
        }
        if self.design_localiser is not None:
            doc["localiser"] = self.design_localiser.describe()
        return doc


def _int8_record(path: Path) -> dict[str, Any]:
    """The int8 model's path and what identifies it (from its sidecar; 'error' when that is unreadable)."""
    try:
        side = read_json(path.with_suffix(".json"), what="int8 model sidecar")
    except DocumentError as exc:
        return {"path": str(path), "error": str(exc)}
    keys = ("fp32_weights_sha256", "input_size", "calibration_frames", "calibration_sha256", "created")
    return {"path": str(path)} | {k: side.get(k) for k in keys}


def write_bundle(
    root: str | Path,
    *,
    localisers: dict[Method, Path],
    settings: SignalSettings,
    frame_cnn: Path | None = None,
    trained_on: dict[str, Any] | None = None,
    created_by: str = "",
    ranges: TrainedRanges | None = None,
    design: FusionDesign | None = None,
) -> Path:
    """Write `bundle.json` in `root` naming checkpoints inside it; returns its path. `ranges`: what the
    training sessions covered (omitted: `analyze` says the trained ranges are unknown)."""
    root = Path(root)
    paths: dict[str, Path | None] = {"frame_cnn": frame_cnn}
    paths.update({str(v): p for v, p in localisers.items()})
    relative: dict[str, str | None] = {}
    for name, path in paths.items():
        if path is None:
            relative[name] = None
            continue
        try:
            relative[name] = str(Path(path).with_suffix(".safetensors").resolve().relative_to(root.resolve()))
        except ValueError as exc:
            raise ConfigError(f"{path}: a bundle's checkpoints must lie inside its folder {root}") from exc
    doc = BundleDocument(
        frame_cnn=relative.pop("frame_cnn"),
        localisers=relative,
        signals=settings.to_dict(),
        trained_on=TrainingRecord.from_dict(trained_on or {}),
        created_by=created_by,
        trained_ranges=None if ranges is None else ranges.to_dict(),
        fusion_design=None if design is None else design.to_dict(),
    )
    return write_json(root / BUNDLE_FILE, doc.to_dict(), default=str)


def check_bundle_target(out: Path) -> None:
    """Refuse to write a bundle over anything but nothing, an empty folder, or a bundle made only of its
    own files (bundle.json, the checkpoints it names and their sidecars): nothing else is ever replaced."""
    if not out.exists() and not out.is_symlink():
        return
    if not out.is_dir():
        raise ConfigError(f"{out} exists and is not a folder; choose another --out")
    entries = sorted(p.name for p in out.iterdir())
    if not entries:
        return
    own = bundle_files(out)
    if own is None:
        raise ConfigError(
            f"{out} exists and is not a spinefuse model bundle (no {BUNDLE_FILE} of a bundle; it holds "
            f"{', '.join(entries[:5])}{', ...' if len(entries) > 5 else ''}); nothing was changed: choose "
            "another --out, or empty the folder"
        )
    foreign = [name for name in entries if name not in own]
    if foreign:
        raise ConfigError(
            f"{out} is a model bundle but also holds {', '.join(foreign[:5])}"
            f"{', ...' if len(foreign) > 5 else ''}, which replacing it would delete; nothing was changed: "
            "move them or choose another --out"
        )


def copy_checkpoint(checkpoint: Path, target: Path) -> Path:
    """Copy `checkpoint` (its .safetensors and JSON sidecar) to `target` (a .safetensors path, in a bundle's
    folder, made if missing); returns `target`."""
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(checkpoint.with_suffix(".safetensors"), target)
    shutil.copy(checkpoint.with_suffix(".json"), target.with_suffix(".json"))
    return target


def bundle_files(root: Path) -> set[str] | None:
    """Names of the entries of folder `root` that belong to the bundle there (bundle.json, the checkpoints
    it names and their sidecars, the folders holding them); None when `root` holds no readable bundle."""
    try:  # lenient on purpose: a bundle.json of the bundle kind marks the folder as a bundle's, valid or not
        doc = read_json(root / BUNDLE_FILE, what="model bundle description")
    except DocumentError:
        return None
    if doc.get("kind") != BUNDLE_KIND:
        return None
    localisers = doc.get("localisers")
    named = [doc.get("frame_cnn"), *(localisers.values() if isinstance(localisers, dict) else ())]
    design = doc.get("fusion_design")
    if isinstance(design, dict):
        named.append(design.get("checkpoint"))
    names = {BUNDLE_FILE}
    for rel in named:
        if isinstance(rel, str) and rel:
            first = Path(rel).parts[0]
            if len(Path(rel).parts) > 1:
                names.add(first)
            else:
                names |= {Path(rel).with_suffix(".safetensors").name, Path(rel).with_suffix(".json").name}
    int8 = doc.get("frame_cnn_int8")
    if isinstance(int8, str) and int8:
        parts = Path(int8).parts
        names |= {parts[0]} if len(parts) > 1 else {int8, Path(int8).with_suffix(".json").name}
    return names


def load_bundle(root: str | Path, *, source: str = "given") -> ModelBundle:
    """Load every model of the bundle in `root`; each localiser must have been trained with the bundle's
    signal settings."""
    from ..models.loading import load_frame_model

    parent = bundle_document_path(root).parent
    doc_path = existing_bundle_document(
        root, f"; train one with `spinefuse train default --out {parent}` or pass --models DIR"
    )
    root = doc_path.parent
    doc = read_bundle_document(doc_path)
    settings = SignalSettings.from_dict(dict(doc.signals))
    localisers: dict[Method, Localiser] = {}
    for variant, rel in doc.localisers.items():
        if variant not in TRUSTED_FIRST:
            raise ConfigError(f"{doc_path}: unknown localiser variant {variant!r}")
        if rel is None:
            continue
        localisers[variant] = _checked(load_localiser(root / rel), settings, doc_path)
    if not localisers:
        raise ConfigError(f"{doc_path}: the bundle names no level localiser")
    frame_model = load_frame_model(root / doc.frame_cnn) if doc.frame_cnn else None
    if frame_model is not None and doc.frame_cnn_int8:
        frame_model = replace(frame_model, int8_model=root / doc.frame_cnn_int8)
    design = doc.design
    if design.name == "early-dropout" and not design.checkpoint:
        raise ConfigError(f"{doc_path}: fusion design early-dropout names no checkpoint")
    design_localiser = None
    if design.checkpoint:
        design_localiser = _checked(load_localiser(root / design.checkpoint), settings, doc_path)
    return ModelBundle(root, frame_model, localisers, settings, doc, source, design_localiser)


def _checked(loc: Localiser, settings: SignalSettings, doc_path: Path) -> Localiser:
    """`loc`, when it was trained with the bundle's signal settings; `ConfigError` otherwise."""
    trained_with = loc.sidecar.signals
    if trained_with is not None and SignalSettings.from_dict(dict(trained_with)) != settings:
        raise ConfigError(
            f"{loc.path}: trained with other signal settings than {doc_path} states; the signals "
            "would not be made the way the model expects"
        )
    return loc


def read_trained_on(bundle_json: str | Path) -> dict[str, Any]:
    """The ``trained_on`` record of a bundle.json (what the models were trained and scored on): families,
    frame-CNN cross-validation, held-out results, as written. Read by `read_bundle_document` (checked
    against the schema); `DocumentError` when the file is missing, corrupt, invalid or has no such record."""
    from ..errors import DocumentError

    document = read_bundle_document(bundle_json)
    if document.trained_on is None:
        raise DocumentError(Path(bundle_json), "corrupt", "a bundle.json must hold a 'trained_on' object")
    return dict(document.trained_on.record)


def models_document(description: Mapping[str, Any]) -> dict[str, Any]:
    """What of a bundle (`ModelBundle.describe()`) a result depends on: weights hashes, architectures,
    preprocessing, signal settings; no paths and no training notes."""
    cnn = description.get("frame_cnn")
    cnn_keys = ("architecture", "classes", "preprocessing", "weights_sha256", "positive_class")
    doc: dict[str, Any] = {
        "frame_cnn": None if cnn is None else {k: cnn.get(k) for k in cnn_keys},
        "localisers": {
            variant: {k: loc.get(k) for k in ("variant", "weights_sha256", "network", "signals")}
            for variant, loc in sorted((description.get("localisers") or {}).items())
        },
        "signals": description.get("signals"),
    }
    design = description.get("fusion_design") or {"name": "early"}
    localiser = design.get("localiser") or {}
    doc["fusion_design"] = {k: v for k, v in design.items() if k != "localiser"} | {
        "weights_sha256": localiser.get("weights_sha256")
    }
    int8 = description.get("frame_cnn_int8")
    if int8:  # only bundles with an int8 model (`spinefuse train quantize`): older keys stay as they were
        doc["frame_cnn_int8"] = {k: int8.get(k) for k in ("fp32_weights_sha256", "calibration_sha256")}
    return doc


def models_sha256(description: Mapping[str, Any]) -> str:
    """The bundle's fingerprint: SHA-256 of `models_document(description)` as canonical JSON (sorted keys,
    no spaces)."""
    return sha256_json(models_document(description))

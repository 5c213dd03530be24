"""Config objects of one shape: `Cls.preset(name)` with a `PRESETS` list on every config with named presets
(an unknown name is a `ConfigError` in the `check_option` style), and `to_dict()` on every config."""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import importlib
import json
from pathlib import Path
from typing import Any

import pytest

import spinefuse
from spinefuse.config import Config
from spinefuse.errors import ConfigError
from spinefuse.fusion.decode import DecodeConfig
from spinefuse.fusion.localiser import LocaliseConfig
from spinefuse.reproduce import ReproduceConfig
from spinefuse.signals.force_config import ForceFilterConfig
from spinefuse.signals.quality import SignalCheckConfig
from spinefuse.signals.settings import SignalSettings
from spinefuse.signals.ultrasound import UltrasoundFilterConfig
from spinefuse.sim.bmode_config import BModeConfig
from spinefuse.sim.cohort import CohortSpec
from spinefuse.sim.corruptions import CorruptionRates
from spinefuse.train.cnn import CNNTrainConfig
from spinefuse.train.fusion import FusionTrainConfig

PACKAGE = Path(spinefuse.__file__).parent

PRESET_CLASSES: dict[type[Any], str] = {
    DecodeConfig: "decoding preset",
    LocaliseConfig: "localisation preset",
    ReproduceConfig: "preset",
    ForceFilterConfig: "force filter preset",
    UltrasoundFilterConfig: "ultrasound filter preset",
    SignalCheckConfig: "signal check preset",
    SignalSettings: "signal preset",
    BModeConfig: "B-mode preset",
    CohortSpec: "cohort preset",
    CorruptionRates: "corruption preset",
    CNNTrainConfig: "CNN training preset",
}


def _classes_defining(method: str) -> set[str]:
    """Names of the classes in the package source that define `method`."""
    found: set[str] = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and any(
                isinstance(item, ast.FunctionDef) and item.name == method for item in node.body
            ):
                found.add(node.name)
    return found


def test_every_class_with_presets_is_covered_here() -> None:
    assert _classes_defining("preset") == {cls.__name__ for cls in PRESET_CLASSES}
    assert not _classes_defining("preset_config") and not _classes_defining("quick")


@pytest.mark.parametrize("cls", list(PRESET_CLASSES), ids=lambda c: c.__name__)
def test_presets_are_listed_and_each_builds_its_own_config(cls: type[Any]) -> None:
    names = cls.PRESETS
    assert isinstance(names, tuple) and names and all(isinstance(n, str) for n in names)
    built = [cls.preset(name) for name in names]
    assert all(type(b) is cls for b in built)
    assert len({repr(b) for b in built}) == len(names)  # no two names give the same settings


@pytest.mark.parametrize(
    ("cls", "what"), list(PRESET_CLASSES.items()), ids=lambda c: getattr(c, "__name__", "")
)
def test_an_unknown_preset_is_a_config_error_naming_the_choices(cls: type[Any], what: str) -> None:
    expected = f"unknown {what} 'no-such-preset' (one of {', '.join(cls.PRESETS)})"
    with pytest.raises(ConfigError) as caught:
        cls.preset("no-such-preset")
    assert str(caught.value) == expected


def test_preset_values_that_other_code_relies_on() -> None:
    assert BModeConfig.preset("paper") == BModeConfig()
    assert BModeConfig.preset("fast").frame_size == (256, 192)
    assert CNNTrainConfig.preset("paper") == CNNTrainConfig()
    quick = CNNTrainConfig.preset("quick", seed=4)
    assert (quick.epochs, quick.input_size, quick.max_frames_per_class, quick.seed) == (3, (64, 64), 150, 4)
    assert SignalSettings.preset("spatial", step_mm=2.0).step_mm == 2.0
    assert SignalSettings.PRESETS == ForceFilterConfig.PRESETS == UltrasoundFilterConfig.PRESETS
    spec = CohortSpec.preset("paper", datasets=(2,), subjects_per_dataset=3)
    assert spec.datasets == (2,) and spec.n_subjects(2) == 3
    assert CohortSpec.preset("paper") == CohortSpec()
    with pytest.raises(ConfigError, match=r"^--subjects must be at least 1$"):
        CohortSpec.preset("paper", subjects_per_dataset=0)
    reproduce = ReproduceConfig.preset("paper", quick=True, seed=5)
    assert (
        reproduce.quick and reproduce.folds == 2 and reproduce.seed == 5 and reproduce.preset_name == "paper"
    )


def _config_classes() -> list[type[Config]]:
    modules = set()
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        if "(Config):" in text:
            rel = path.relative_to(PACKAGE.parent).with_suffix("")
            modules.add(".".join(rel.parts))
    for name in sorted(modules):
        importlib.import_module(name)
    seen: list[type[Config]] = []
    todo = list(Config.__subclasses__())
    while todo:
        cls = todo.pop()
        seen.append(cls)
        todo.extend(cls.__subclasses__())
    return sorted(seen, key=lambda c: c.__qualname__)


def test_every_config_has_to_dict_with_every_field() -> None:
    classes = _config_classes()
    assert len(classes) >= 25
    built = 0
    for cls in classes:
        assert dataclasses.is_dataclass(cls), cls
        try:
            config = cls()
        except TypeError:  # a config without defaults for every field (e.g. CaptureProtocol)
            continue
        doc = config.to_dict()
        assert {f.name for f in dataclasses.fields(config)} <= set(doc), cls
        json.dumps(doc)
        built += 1
    assert built >= 20


def test_to_dict_records_what_asdict_recorded() -> None:
    """Checkpoint sidecars and study files keep their content, and resuming keeps its keys."""
    cnn = CNNTrainConfig.preset("quick", imagenet="weights.pt")
    assert cnn.to_dict() == dataclasses.asdict(cnn)
    old_key = hashlib.sha256(
        json.dumps(dataclasses.asdict(cnn) | {"threads": None}, sort_keys=True, default=str).encode()
    ).hexdigest()[:12]
    assert cnn.key() == old_key
    fusion = FusionTrainConfig(epochs=7)
    assert fusion.to_dict() == dataclasses.asdict(fusion) and fusion.to_dict()["network"]["n_maps"] == 32

    config = ReproduceConfig.preset("paper", quick=True)
    doc = config.to_dict()
    assert doc["preset"] == "paper" and "preset_name" not in doc
    old = dataclasses.asdict(config)
    old["preset"] = old.pop("preset_name")
    old_reproduce_key = hashlib.sha256(
        json.dumps(old | {"workers": None}, sort_keys=True, default=str).encode()
    ).hexdigest()[:16]
    assert config.key() == old_reproduce_key

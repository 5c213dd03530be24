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

import numpy as np
import pytest

import spinefuse
from spinefuse.config import Config, plain, record_dict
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


def _declared_keys(cls: type[Config]) -> list[str]:
    """The keys ``to_dict()`` gives a config built with its defaults, in order, from the fields and the
    class's DICT_* variables."""
    assert dataclasses.is_dataclass(cls), cls
    names = [f.name for f in dataclasses.fields(cls)]
    omitted = set(cls.DICT_OMIT) | set(cls.DICT_OMIT_DEFAULT)  # the latter: configs built with defaults
    assert omitted | set(cls.DICT_RENAME) <= set(names), cls
    kept = [cls.DICT_RENAME.get(n, n) for n in names if n not in omitted]
    return kept + list(cls.DICT_EXTRA)


def test_every_config_has_to_dict_with_every_field() -> None:
    classes = _config_classes()
    assert len(classes) >= 50
    built = 0
    for cls in classes:
        expected = _declared_keys(cls)
        try:
            config = cls()
        except TypeError:  # a config without defaults for every field (e.g. CaptureProtocol)
            continue
        doc = config.to_dict()
        if cls.to_dict is Config.to_dict:
            assert list(doc) == expected, cls
        else:  # a record of its own shape keeps every field
            assert {f.name for f in dataclasses.fields(config)} <= set(doc), cls
        json.dumps(doc)
        built += 1
    assert built >= 30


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


QUICK_CNN = {
    "architecture": "resnet18",
    "mode": "random",
    "epochs": 3,
    "lr": 0.0005,
    "lr_step_epochs": 2,
    "lr_gamma": 0.1,
    "batch_size": 32,
    "input_size": (64, 64),
    "max_frames_per_class": 150,
    "seed": 0,
    "threads": None,
    "imagenet": None,
    "augment": None,
    "standardise": False,
}
"""`CNNTrainConfig.preset("quick", mode="random").to_dict()`."""
STEADY_LISTED = {
    "speed_window_s": 1.0,
    "speed_band": [0.5, 1.5],
    "normal_band": [0.5, 1.5],
    "settle_s": 1.0,
    "min_fraction": 0.2,
}
FORCE_NOTED = {
    "name": "paper",
    "domain": "time",
    "drift_cutoff": 0.05,
    "lowpass_cutoff": 0.3,
    "order": 2,
    "zero_phase": True,
    "normalised": False,
    "pairing_rate_hz": None,
    "max_bridge_s": 0.5,
    "selection_band_mm": [15.0, 80.0],
    "robust": True,
    "percentiles": [1.0, 99.0],
    "despike_sigma": 5.0,
    "despike_window_s": 0.1,
    "steady": STEADY_LISTED,
    "note": "f",
    "cutoff_unit": "Hz",
}
"""`ForceFilterConfig(note="f").to_dict()`."""
US_NOTED = {
    "name": "paper",
    "domain": "time",
    "lowpass_cutoff": 0.3,
    "order": 2,
    "zero_phase": True,
    "normalised": False,
    "time_step_s": None,
    "max_bridge_s": 0.5,
    "stride": 1,
    "note": "u",
    "cutoff_unit": "Hz",
}
"""`UltrasoundFilterConfig(note="u").to_dict()`."""


def _records() -> list[tuple[str, Any, dict[str, Any]]]:
    """A representative instance of every class whose ``to_dict`` became `Config`'s (or `record_dict`),
    with the dict its hand-written method gave (tuples and lists as they were)."""
    from spinefuse.cohort.records import CohortTask
    from spinefuse.evaluate.compare import CompareConfig, PairedComparison
    from spinefuse.evaluate.levels import SessionScores
    from spinefuse.facet.detect import FacetPlaneResult
    from spinefuse.facet.evaluate import DetectedPlane, FacetTable
    from spinefuse.fusion.calibration import ReliabilityBins
    from spinefuse.fusion.decode import Durations, LengthStats
    from spinefuse.fusion.designs import FusionDesign
    from spinefuse.models.frames import Preprocessing
    from spinefuse.models.mstcn_numpy import MSTCNConfig
    from spinefuse.models.scoring_config import ScoringConfig
    from spinefuse.signals.grid import SpatialGrid, SpineAxis
    from spinefuse.signals.quality import SignalQuality
    from spinefuse.studies.cnn import FoldResult
    from spinefuse.studies.unseen.outcomes import ConventionOutcome, MethodOutcome, SessionOutcome
    from spinefuse.studies.unseen.run import UnseenConfig
    from spinefuse.studies.unseen.study import AbstentionCounts, BundleInfo
    from spinefuse.train.adapt.config import AdaptConfig
    from spinefuse.train.default import DefaultModelsConfig
    from spinefuse.train.quantize import CalibrationSource

    noted = SignalSettings(ForceFilterConfig(note="f"), UltrasoundFilterConfig(note="u"), step_mm=2.0)
    scores = SessionScores(levels=(), frame_accuracy=0.5, edit=0.25, session="s9")
    return [
        (
            "CohortTask",
            CohortTask(3, "s1", "p1", Path("/data/s1.mcap"), dataset=2, split="test", bmi=24.5),
            {
                "session_id": "s1",
                "subject_id": "p1",
                "path": "/data/s1.mcap",
                "dataset": 2,
                "split": "test",
                "bmi": 24.5,
                "force_setpoint_n": None,
                "speed_mm_s": None,
            },
        ),
        (
            "PairedComparison",
            PairedComparison(
                "force",
                "fusion",
                12,
                9,
                7,
                3,
                1,
                6,
                2,
                1,
                0.25,
                "exact",
                0.625,
                -0.5,
                4.5,
                CompareConfig(seed=3),
                "no significant difference",
                {"p1": 1, "p2": 1},
                0.5,
                3,
            ),
            {
                "a": "force",
                "b": "fusion",
                "n_pairs": 12,
                "a_correct": 9,
                "b_correct": 7,
                "a_only": 3,
                "b_only": 1,
                "n_subjects": 6,
                "subjects_a_better": 2,
                "subjects_b_better": 1,
                "p_value": 0.25,
                "p_method": "exact",
                "p_sign": 0.625,
                "ci_low": -0.5,
                "ci_high": 4.5,
                "config": {
                    "resamples": 10000,
                    "confidence": 0.95,
                    "alpha": 0.05,
                    "seed": 3,
                    "min_subjects": 5,
                    "max_exact_subjects": 20,
                    "permutations": 100000,
                },
                "verdict": "no significant difference",
                "subject_differences": {"p1": 1, "p2": 1},
                "p_adjusted": 0.5,
                "adjusted_over": 3,
                "difference": 2,
                "sentence": "No significant difference between force and fusion (force 9/12, fusion 7/12; "
                "3 level(s) only force got, 1 only fusion got; 6 subjects: 2 favour force, 1 favour fusion, "
                "3 neither; exact sign-flip permutation test over subjects p = 0.25, Holm-adjusted over 3 "
                "comparisons p = 0.5; sign test over subjects p = 0.625; 95% bootstrap interval of the "
                "difference [-0.5, +4.5] levels, resampling the 6 subjects).",
            },
        ),
        (
            "FacetPlaneResult",
            FacetPlaneResult(
                "left", 41.5, 0.875, 123456789, (0.5, -0.25, 0.125), labelled_mm=40.0, error_mm=1.5
            ),
            {
                "side": "left",
                "position_mm": 41.5,
                "probability": 0.875,
                "t_ns": 123456789,
                "base_position_m": [0.5, -0.25, 0.125],
                "labelled_mm": 40.0,
                "error_mm": 1.5,
                "within_threshold": True,
            },
        ),
        (
            "FacetPlaneResult unlabelled",
            FacetPlaneResult("right", 12.0, 0.5, 7, None),
            {
                "side": "right",
                "position_mm": 12.0,
                "probability": 0.5,
                "t_ns": 7,
                "base_position_m": None,
                "labelled_mm": None,
                "error_mm": None,
                "within_threshold": None,
            },
        ),
        (
            "DetectedPlane",
            DetectedPlane("left", 12.5, 0.75, 4),
            {"side": "left", "position_mm": 12.5, "probability": 0.75, "index": 4},
        ),
        (
            "FacetTable",
            FacetTable(10, 7, 1.25, 0.5, 3, 6.5, None),
            {
                "n": 10,
                "within": 7,
                "within_mean_mm": 1.25,
                "within_std_mm": 0.5,
                "beyond": 3,
                "beyond_mean_mm": 6.5,
                "beyond_std_mm": None,
                "threshold_mm": 5.0,
                "ddof": 0,
            },
        ),
        (
            "ReliabilityBins",
            ReliabilityBins(
                np.array([0.0, 0.5, 1.0]), np.array([0.25, 0.75]), np.array([0.5, 1.0]), np.array([2, 2])
            ),
            {
                "edges": [0.0, 0.5, 1.0],
                "confidence": [0.25, 0.75],
                "accuracy": [0.5, 1.0],
                "counts": [2, 2],
                "ece": 0.25,
            },
        ),
        (
            "Durations",
            Durations(LengthStats(20.5, 30.0, 12), LengthStats(2.5, 5.0, 10), "labels"),
            {
                "level_mm": {"low_mm": 20.5, "typical_mm": 30.0, "n": 12},
                "gap_mm": {"low_mm": 2.5, "typical_mm": 5.0, "n": 10},
                "source": "labels",
            },
        ),
        (
            "DecodeConfig",
            DecodeConfig(min_fraction=0.25, max_substates=16),
            {"min_fraction": 0.25, "divide_by_priors": True, "prob_floor": 1e-06, "max_substates": 16},
        ),
        (
            "FusionDesign",
            FusionDesign(
                "gated",
                weights=(0.75, 1.25),
                gate=(0.5, 3.0),
                checkpoint="early.pt",
                validation={"sessions": ["a"], "candidates": {"late": {"nll": 1.5}}},
            ),
            {
                "name": "gated",
                "weights": [0.75, 1.25],
                "gate": [0.5, 3.0],
                "checkpoint": "early.pt",
                "validation": {"sessions": ["a"], "candidates": {"late": {"nll": 1.5}}},
            },
        ),
        (
            "LocaliseConfig",
            LocaliseConfig(
                constrained=False,
                decode=DecodeConfig(prob_floor=1e-3),
                abstain_below=0.25,
                fusion_design="late",
            ),
            {
                "constrained": False,
                "decode": {
                    "min_fraction": 0.5,
                    "divide_by_priors": True,
                    "prob_floor": 0.001,
                    "max_substates": 64,
                },
                "calibrated": True,
                "abstain_below": 0.25,
                "fusion_design": "late",
            },
        ),
        (
            "Preprocessing",
            Preprocessing(input_size=(64, 48), channels=1),
            {
                "input_size": [64, 48],
                "mean": [0.485, 0.456, 0.406],
                "std": [0.229, 0.224, 0.225],
                "channels": 1,
            },
        ),
        (
            "MSTCNConfig",
            MSTCNConfig(n_stages=2, dropout=0.25),
            {"in_channels": 2, "n_classes": 7, "n_stages": 2, "n_layers": 9, "n_maps": 32, "dropout": 0.25},
        ),
        (
            "ScoringConfig",
            ScoringConfig(input_size=(96, 64), threads=2, export_root="/tmp/x"),
            {
                "batch_size": 32,
                "stride": 3,
                "input_size": [96, 64],
                "threads": 2,
                "device": "auto",
                "optimize": True,
                "backend": "auto",
                "precision": "fp32",
                "gpu_batch_size": 128,
                "prefetch": 2,
                "export_root": "/tmp/x",
            },
        ),
        (
            "ReproduceConfig",
            ReproduceConfig.preset("paper", quick=True, seed=5),
            {
                "preset": "paper",
                "quick": True,
                "seed": 5,
                "subjects": ((1, 6), (2, 4), (3, 4)),
                "setpoints_n": (2.0, 10.0, 15.0),
                "speeds_mm_s": (20.0,),
                "frame_size": (96, 72),
                "workers": 1,
                "architectures": ("resnet18",),
                "folds": 2,
                "cnn": QUICK_CNN,
                "fusion": {
                    "variant": "fusion",
                    "epochs": 25,
                    "lr": 0.0005,
                    "seed": 0,
                    "network": {
                        "in_channels": 2,
                        "n_classes": 7,
                        "n_stages": 3,
                        "n_layers": 9,
                        "n_maps": 32,
                        "dropout": 0.5,
                    },
                    "modality_dropout": 0.0,
                },
                "fusion_seeds": (0,),
                "facet": True,
                "facet_cnn": QUICK_CNN,
                "force_figures": True,
            },
        ),
        (
            "SignalCheckConfig",
            SignalCheckConfig(band_mm=(20.0, 50.0), contrast_percentiles=(10.0, 90.0)),
            {
                "name": "default",
                "enabled": True,
                "band_mm": [20.0, 50.0],
                "min_band_fraction": 0.6,
                "min_autocorrelation": 0.35,
                "min_contrast": 0.05,
                "min_agreement": 7.1,
                "contrast_percentiles": [10.0, 90.0],
            },
        ),
        (
            "SignalQuality",
            SignalQuality("force", True, 0.75, 0.5, 32.0, None, 200, 199.0, {"min_band_fraction": 0.6}),
            {
                "modality": "force",
                "informative": True,
                "band_fraction": 0.75,
                "autocorrelation": 0.5,
                "dominant_period_mm": 32.0,
                "contrast": None,
                "n_samples": 200,
                "length_mm": 199.0,
                "thresholds": {"min_band_fraction": 0.6},
                "reason": None,
            },
        ),
        ("SignalSettings", noted, {"force": FORCE_NOTED, "us": US_NOTED, "step_mm": 2.0}),
        ("UltrasoundFilterConfig", UltrasoundFilterConfig(note="u"), US_NOTED),
        ("ForceFilterConfig", ForceFilterConfig(note="f"), FORCE_NOTED),
        (
            "ForceFilterConfig spatial",
            ForceFilterConfig(
                domain="space", drift_cutoff=0.125, lowpass_cutoff=0.25, selection_band_mm=(20.0, 70.0)
            ),
            FORCE_NOTED
            | {
                "domain": "space",
                "drift_cutoff": 0.125,
                "lowpass_cutoff": 0.25,
                "selection_band_mm": [20.0, 70.0],
                "note": "",
                "cutoff_unit": "cycles/mm",
            },
        ),
        (
            "SpineAxis",
            SpineAxis(np.array([0.5, 0.25, 0.125]), np.array([1.0, 0.0, 0.0]), "pca", 0.75, span_mm=120.0),
            {
                "origin_m": [0.5, 0.25, 0.125],
                "direction": [1.0, 0.0, 0.0],
                "method": "pca",
                "lateral_rms_mm": 0.75,
                "span_mm": 120.0,
            },
        ),
        ("SpatialGrid", SpatialGrid(10.0, 1.0, 5), {"start_mm": 10.0, "step_mm": 1.0, "n": 5}),
        (
            "FoldResult",
            FoldResult(0.875, 7, 0.75, ("s1", "s2"), ("s3",), ("s4", "s5")),
            {
                "heldout_accuracy": 0.875,
                "best_epoch": 7,
                "inner_val_accuracy": 0.75,
                "inner_train": ("s1", "s2"),
                "inner_val": ("s3",),
                "heldout": ("s4", "s5"),
            },
        ),
        (
            "unseen SessionOutcome",
            SessionOutcome(
                "grabber",
                "s9",
                "10 N, 20 mm/s",
                {"force": MethodOutcome("force", scores, (), True, inputs_removed=("us",))},
                ConventionOutcome("applied", "reaction", "strong", "evidence"),
                {"force": True, "us": False},
                ("w1", "w2"),
                1.5,
            ),
            {
                "family": "grabber",
                "session_id": "s9",
                "conditions": "10 N, 20 mm/s",
                "methods": {
                    "force": {
                        "method": "force",
                        "ran": True,
                        "reason": None,
                        "method_abstained": None,
                        "level_flags": False,
                        "inputs_removed": ["us"],
                        "scores": {
                            "session": "s9",
                            "min_length": 1,
                            "n_correct": 0,
                            "n_abstained": 0,
                            "n_wrong": 0,
                            "n_missed": 0,
                            "n_false_positives": 0,
                            "n_levels": 0,
                            "mean_distance_mm": None,
                            "frame_accuracy_pct": 0.5,
                            "f1": {},
                            "f1_counts": {},
                            "edit": 0.25,
                            "abstained": [],
                            "levels": [],
                            "extra_levels": [],
                        },
                        "raw_scores": None,
                        "levels": [],
                    }
                },
                "convention": {
                    "truth": "applied",
                    "decided": "reaction",
                    "strength": "strong",
                    "source": "evidence",
                },
                "informative": {"force": True, "us": False},
                "warnings": ["w1", "w2"],
                "analysis_s": 1.5,
            },
        ),
        (
            "unseen SessionOutcome bare",
            SessionOutcome("paper", "s8", "", {}),
            {
                "family": "paper",
                "session_id": "s8",
                "conditions": "",
                "methods": {},
                "convention": None,
                "informative": None,
                "warnings": [],
                "analysis_s": None,
            },
        ),
        (
            "UnseenConfig",
            UnseenConfig(families=("grabber", "phantom"), subjects=2, frame_size=(64, 48)),
            {
                "families": ["grabber", "phantom"],
                "subjects": 2,
                "seed": 1000,
                "frame_size": [64, 48],
                "low_confidence": 0.5,
            },
        ),
        (
            "AbstentionCounts",
            AbstentionCounts(3, 15, 10, 2, 3, 1, 0, None, 1, 0, 2, 1, None, 0),
            {
                "sessions": 3,
                "levels": 15,
                "correct": 10,
                "wrong": 2,
                "missed": 3,
                "abstained": 1,
                "false_positives": 0,
                "method_abstained_sessions": None,
                "abstained_levels": 1,
                "correct_abstained": 0,
                "low_confidence": 2,
                "confident_wrong": 1,
                "raw_correct": None,
                "not_run_sessions": 0,
            },
        ),
        (
            "BundleInfo",
            BundleInfo("/b", "abc", "desc", ("paper", "invivo"), "recipe", {"subjects": 3}, "spinefuse 1.0"),
            {
                "root": "/b",
                "models_sha256": "abc",
                "description": "desc",
                "families": ["paper", "invivo"],
                "families_source": "recipe",
                "recipe": {"subjects": 3},
                "created_by": "spinefuse 1.0",
            },
        ),
        (
            "AdaptConfig",
            AdaptConfig(epochs=2, max_frames_per_class=None, threads=1),
            {
                "epochs": 2,
                "lr": 0.0002,
                "batch_size": 32,
                "max_frames_per_class": None,
                "margin_mm": 1.0,
                "min_levels": 2,
                "val_fraction": 0.34,
                "localiser_epochs": 20,
                "localiser_lr": 0.0002,
                "seed": 0,
                "threads": 1,
            },
        ),
        (
            "DefaultModelsConfig",
            DefaultModelsConfig(subjects=2, families=("paper",), signals=noted),
            {
                "subjects": 2,
                "families": ("paper",),
                "held_out_families": ("grabber",),
                "held_out_subjects": 2,
                "setpoints_n": (10.0, 15.0),
                "speeds_mm_s": (20.0,),
                "frame_size": (128, 96),
                "seed": 0,
                "cnn": QUICK_CNN
                | {
                    "architecture": "small_resnet",
                    "epochs": 12,
                    "lr_step_epochs": 6,
                    "input_size": (48, 48),
                    "max_frames_per_class": 300,
                    "augment": {
                        "zoom": [0.85, 1.15],
                        "shift": 0.1,
                        "mirror_probability": 0.5,
                        "gamma": [0.7, 1.4],
                        "contrast": [0.7, 1.3],
                        "gain": [-0.15, 0.15],
                        "noise_std": 0.04,
                    },
                },
                "fusion_epochs": 40,
                "fusion_dropout": 0.5,
                "signals": {"force": FORCE_NOTED, "us": US_NOTED, "step_mm": 2.0},
            },
        ),
        (
            "CalibrationSource",
            CalibrationSource("rec1", "ff00", (0, 5, 9)),
            {"name": "rec1", "input_sha256": "ff00", "frames": 3},
        ),
    ]


RECORDS = _records()


@pytest.mark.parametrize(("record", "expected"), [r[1:] for r in RECORDS], ids=[r[0] for r in RECORDS])
def test_to_dict_gives_what_the_hand_written_method_gave(record: Any, expected: dict[str, Any]) -> None:
    """Same keys in the same order, same values, tuples and lists where they were (so the same JSON)."""
    doc = record.to_dict()
    assert doc == expected
    assert json.dumps(doc) == json.dumps(expected)  # key order at every depth


def test_record_dict_of_named_tuples_and_plain_dataclasses() -> None:
    from spinefuse.fusion.decode import LengthStats
    from spinefuse.levels.segments import SegmentCounts

    stats = LengthStats(1.5, 2.0, 3)
    assert record_dict(stats) == stats._asdict() == {"low_mm": 1.5, "typical_mm": 2.0, "n": 3}
    assert plain((stats, (1, 2))) == ({"low_mm": 1.5, "typical_mm": 2.0, "n": 3}, (1, 2))
    counts = SegmentCounts(*range(len(SegmentCounts._fields)))
    assert record_dict(counts) == counts._asdict()

    @dataclasses.dataclass
    class Bare:
        where: Path
        sizes: tuple[int, int]

    assert record_dict(Bare(Path("a/b"), (1, 2))) == {"where": "a/b", "sizes": (1, 2)}
    with pytest.raises(TypeError, match="neither a dataclass nor a named tuple"):
        record_dict((1, 2))

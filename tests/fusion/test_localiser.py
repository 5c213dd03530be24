"""Running a localiser: classes and level estimates from probabilities, confidence, and reliance."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from spinefuse.errors import ConfigError
from spinefuse.fusion.localiser import LocaliseConfig, Localiser, load_localiser, localise
from spinefuse.fusion.sequence import make_sequence
from spinefuse.models.checkpoint import Calibration, LocaliserSidecar, save_checkpoint
from spinefuse.models.mstcn import MSTCN, MSTCNConfig


class ForceOnly(torch.nn.Module):
    """Stage outputs 1×N×7×T: L5 (class 1) where the force channel exceeds 0.5, else background."""

    def forward(self, x: torch.Tensor, mask: Any = None) -> torch.Tensor:
        force = x[:, 0]
        logits = torch.zeros(x.shape[0], 7, x.shape[2])
        logits[:, 1] = 8.0 * (force - 0.5)
        return logits[None]


def _sequence(force: np.ndarray, us: np.ndarray) -> Any:
    x = np.arange(len(force), dtype=np.float64)
    return make_sequence("s", "S", x, force, us, np.ones(len(x), dtype=bool), None)


def test_levels_confidence_and_reliance_follow_the_network() -> None:
    force = np.zeros(100)
    force[40:60] = 1.0
    seq = _sequence(force, np.full(100, 0.3))
    loc = localise(Localiser(ForceOnly(), "fusion", LocaliserSidecar("fusion", {}), "", Path("x")), seq)
    assert list(loc.found) == ["L5"]
    level = loc.levels["L5"]
    assert (level.start_mm, level.end_mm, level.n_runs) == (39.5, 59.5, 1)
    p_l5 = np.exp(4.0) / (np.exp(4.0) + 6.0)  # softmax of logit 4 against six zeros
    assert level.confidence == pytest.approx(p_l5, rel=1e-6)
    # removing force flips the prediction inside the run; removing ultrasound changes nothing
    assert loc.reliance is not None
    assert np.all(loc.reliance["us"] == 0.0)
    assert loc.reliance["force"][50] == pytest.approx(p_l5 - np.exp(-4.0) / (np.exp(-4.0) + 6.0), rel=1e-6)
    assert loc.level_reliance("L5") == {"force": 1.0, "us": 0.0, "either": 0.0}
    trusted = loc.trusted()
    assert trusted is not None and trusted[50] == "force"
    assert trusted[10] == "either"  # background: the force there is already 0, removing it changes nothing
    single = localise(Localiser(ForceOnly(), "force", LocaliserSidecar("force", {}), "", Path("x")), seq)
    assert single.reliance is None and single.trusted() is None


def test_unchanged_samples_are_either() -> None:
    seq = _sequence(np.zeros(30), np.zeros(30))
    loc = localise(Localiser(ForceOnly(), "fusion", LocaliserSidecar("fusion", {}), "", Path("x")), seq)
    assert loc.trusted() == ["either"] * 30 and loc.found == {}


class TwoLevels(torch.nn.Module):
    """L5 (logit 4) where force is 1, a weak L4 (logit 1.2) where the US is 1, gap (logit 1) elsewhere."""

    def forward(self, x: torch.Tensor, mask: Any = None) -> torch.Tensor:
        logits = torch.zeros(x.shape[0], 7, x.shape[2])
        logits[:, 1] = 8.0 * (x[:, 0] - 0.5)
        logits[:, 2] = 1.2 * x[:, 1]
        logits[:, 6] = (1.0 - x[:, 0]) * (1.0 - x[:, 1])
        return logits[None]


def _two_levels() -> Any:
    force, us = np.zeros(120), np.zeros(120)
    force[20:40] = 1.0
    us[60:80] = 1.0
    return _sequence(force, us)


def test_a_low_confidence_level_is_abstained() -> None:
    loc = localise(
        Localiser(TwoLevels(), "fusion", LocaliserSidecar("fusion", {}), "", Path("x")),
        _two_levels(),
        reliance=False,
    )
    assert list(loc.levels)[:2] == ["L5", "L4"]
    l5, l4 = loc.levels["L5"], loc.levels["L4"]
    assert (l5.start_mm, l5.end_mm) == (19.5, 39.5) and (l4.start_mm, l4.end_mm) == (59.5, 79.5)
    assert l4.confidence == pytest.approx(np.exp(1.2) / (np.exp(1.2) + 5.0 + np.exp(-4.0)), rel=1e-6)  # 0.40
    assert l4.abstained and not l5.abstained
    assert "L4" not in loc.found and "L5" in loc.found
    # a lower threshold finds it
    lenient = localise(
        Localiser(TwoLevels(), "fusion", LocaliserSidecar("fusion", {}), "", Path("x")),
        _two_levels(),
        reliance=False,
        config=LocaliseConfig(abstain_below=0.3),
    )
    assert not lenient.levels["L4"].abstained


def test_the_sidecar_temperature_calibrates_and_the_raw_argmax_is_kept() -> None:
    side = LocaliserSidecar("fusion", {}, calibration=Calibration(2.0))
    loc = localise(Localiser(TwoLevels(), "fusion", side, "", Path("x")), _two_levels(), reliance=False)
    assert loc.temperature == 2.0
    assert loc.levels["L5"].confidence == pytest.approx(np.exp(2.0) / (np.exp(2.0) + 6.0), rel=1e-6)
    assert loc.raw_classes is not None and loc.raw_classes[30] == 1 and loc.raw_classes[70] == 2
    # the raw argmax calls the sacrum a gap; decoded, a gap cannot come before L5
    assert loc.raw_classes[10] == 6 and loc.classes[10] == 0 and loc.classes[50] == 6
    raw = localise(
        Localiser(TwoLevels(), "fusion", side, "", Path("x")),
        _two_levels(),
        reliance=False,
        config=LocaliseConfig.preset("raw"),
    )
    assert raw.temperature == 1.0 and not raw.constrained
    assert np.array_equal(raw.classes, raw.raw_classes)  # type: ignore[arg-type]
    assert raw.levels["L5"].confidence == pytest.approx(np.exp(4.0) / (np.exp(4.0) + 6.0), rel=1e-6)


def _save(tmp_path: Path, name: str, network: MSTCNConfig, sidecar: dict[str, Any]) -> Path:
    return save_checkpoint(tmp_path / name, MSTCN(network), {"network": network.to_dict(), **sidecar})


def test_load_localiser_checks_its_sidecar(tmp_path: Path) -> None:
    two = MSTCNConfig(in_channels=2, n_layers=2)
    good = _save(tmp_path, "good", two, {"kind": "level-localiser", "variant": "fusion"})
    loc = load_localiser(good)
    assert loc.variant == "fusion" and len(loc.weights_sha256) == 64
    assert loc.describe()["weights_sha256"] == loc.weights_sha256
    wrong_kind = _save(tmp_path, "cnn", two, {"kind": "frame-classifier", "variant": "fusion"})
    with pytest.raises(ConfigError, match="not a level-localiser"):
        load_localiser(wrong_kind)
    wrong_inputs = _save(tmp_path, "force", two, {"kind": "level-localiser", "variant": "force"})
    with pytest.raises(ConfigError, match=r"has 2 inputs .* needs 1"):
        load_localiser(wrong_inputs)
    with pytest.raises(ConfigError, match="unknown variant"):
        load_localiser(_save(tmp_path, "odd", two, {"kind": "level-localiser", "variant": "both"}))

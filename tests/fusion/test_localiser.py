"""Running a localiser: classes and level estimates from probabilities, confidence, and reliance."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from spinefuse.errors import ConfigError
from spinefuse.fusion.localiser import Localiser, load_localiser, localise
from spinefuse.fusion.sequence import make_sequence
from spinefuse.models.checkpoint import save_checkpoint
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
    loc = localise(Localiser(ForceOnly(), "fusion", {}, "", Path("x")), seq)
    assert list(loc.levels) == ["L5"]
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
    single = localise(Localiser(ForceOnly(), "force", {}, "", Path("x")), seq)
    assert single.reliance is None and single.trusted() is None


def test_unchanged_samples_are_either() -> None:
    seq = _sequence(np.zeros(30), np.zeros(30))
    loc = localise(Localiser(ForceOnly(), "fusion", {}, "", Path("x")), seq)
    assert loc.trusted() == ["either"] * 30 and loc.levels == {}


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

"""Running a localiser: classes and level estimates from probabilities, confidence, and reliance."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.fusion.localiser import LocaliseConfig, Localiser, load_localiser, localise
from spinefuse.fusion.sequence import make_sequence
from spinefuse.models.checkpoint import Calibration, LocaliserSidecar, load_state, save_checkpoint
from spinefuse.models.mstcn import MSTCN, MSTCNConfig


def force_only() -> Any:
    """A network whose stage outputs 1×N×7×T are L5 (class 1) where the force channel exceeds 0.5, else
    background."""

    def network(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        logits = np.zeros((x.shape[0], 7, x.shape[2]), dtype=np.float32)
        logits[:, 1] = 8.0 * (x[:, 0] - 0.5)
        return logits[None]

    return network


def _sequence(force: np.ndarray, us: np.ndarray) -> Any:
    x = np.arange(len(force), dtype=np.float64)
    return make_sequence("s", "S", x, force, us, np.ones(len(x), dtype=bool), None)


def test_levels_confidence_and_reliance_follow_the_network() -> None:
    force = np.zeros(100)
    force[40:60] = 1.0
    seq = _sequence(force, np.full(100, 0.3))
    loc = localise(Localiser(force_only(), "fusion", LocaliserSidecar("fusion", {}), "", Path("x")), seq)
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
    single = localise(Localiser(force_only(), "force", LocaliserSidecar("force", {}), "", Path("x")), seq)
    assert single.reliance is None and single.trusted() is None


def test_unchanged_samples_are_either() -> None:
    seq = _sequence(np.zeros(30), np.zeros(30))
    loc = localise(Localiser(force_only(), "fusion", LocaliserSidecar("fusion", {}), "", Path("x")), seq)
    assert loc.trusted() == ["either"] * 30 and loc.found == {}


def two_levels_network() -> Any:
    """A network: L5 (logit 4) where force is 1, a weak L4 (logit 1.2) where the US is 1, gap (logit 1)
    elsewhere."""

    def network(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        logits = np.zeros((x.shape[0], 7, x.shape[2]), dtype=np.float32)
        logits[:, 1] = 8.0 * (x[:, 0] - 0.5)
        logits[:, 2] = 1.2 * x[:, 1]
        logits[:, 6] = (1.0 - x[:, 0]) * (1.0 - x[:, 1])
        return logits[None]

    return network


def _two_levels() -> Any:
    force, us = np.zeros(120), np.zeros(120)
    force[20:40] = 1.0
    us[60:80] = 1.0
    return _sequence(force, us)


def test_a_low_confidence_level_is_abstained() -> None:
    loc = localise(
        Localiser(two_levels_network(), "fusion", LocaliserSidecar("fusion", {}), "", Path("x")),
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
        Localiser(two_levels_network(), "fusion", LocaliserSidecar("fusion", {}), "", Path("x")),
        _two_levels(),
        reliance=False,
        config=LocaliseConfig(abstain_below=0.3),
    )
    assert not lenient.levels["L4"].abstained


def test_the_sidecar_temperature_calibrates_and_the_raw_argmax_is_kept() -> None:
    side = LocaliserSidecar("fusion", {}, calibration=Calibration(2.0))
    loc = localise(
        Localiser(two_levels_network(), "fusion", side, "", Path("x")), _two_levels(), reliance=False
    )
    assert loc.temperature == 2.0
    assert loc.levels["L5"].confidence == pytest.approx(np.exp(2.0) / (np.exp(2.0) + 6.0), rel=1e-6)
    assert loc.raw_classes is not None and loc.raw_classes[30] == 1 and loc.raw_classes[70] == 2
    # the raw argmax calls the sacrum a gap; decoded, a gap cannot come before L5
    assert loc.raw_classes[10] == 6 and loc.classes[10] == 0 and loc.classes[50] == 6
    raw = localise(
        Localiser(two_levels_network(), "fusion", side, "", Path("x")),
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


def test_the_shipped_localisers_in_numpy_localise_as_the_torch_networks_did(labelled_session: Path) -> None:
    """The shipped bundle on a short simulated session (SIMULATED): classes, levels and probabilities of
    the numpy localisers equal those of the torch MS-TCN built from the same weights."""
    import torch

    from spinefuse.fusion.bundle import SHIPPED_BUNDLE, load_bundle
    from spinefuse.io import open_session
    from spinefuse.train.fusion import session_sequence

    bundle = load_bundle(SHIPPED_BUNDLE)
    session = open_session(labelled_session)
    seq = session_sequence(
        session, bundle.frame_model, session_id="scan", subject_id="S", settings=bundle.settings
    )
    valid = seq.valid.copy()
    valid[len(valid) // 2 : len(valid) // 2 + 12] = False  # a gap of invalid samples in the middle
    seq = make_sequence("scan", "S", seq.positions_mm, *seq.inputs.astype(np.float64), valid, seq.labels)
    for variant, loc in bundle.localisers.items():
        module = MSTCN(MSTCNConfig(**loc.sidecar.network)).eval()  # type: ignore[arg-type]
        module.load_state_dict(load_state(loc.path)[0])

        def run_torch(x: np.ndarray, mask: np.ndarray, module: MSTCN = module) -> np.ndarray:
            with torch.inference_mode():
                return module(torch.from_numpy(x), torch.from_numpy(mask)).numpy()

        reference = Localiser(run_torch, loc.variant, loc.sidecar, loc.weights_sha256, loc.path)
        got, expected = localise(loc, seq), localise(reference, seq)
        np.testing.assert_allclose(got.probabilities, expected.probabilities, rtol=0, atol=1e-5)
        assert np.array_equal(got.classes, expected.classes), variant
        assert got.levels.keys() == expected.levels.keys() and len(got.levels) >= 3, variant
        for name, level in got.levels.items():
            other = expected.levels[name]
            assert (level.start_mm, level.end_mm, level.abstained) == (
                other.start_mm,
                other.end_mm,
                other.abstained,
            )
            assert level.confidence == pytest.approx(other.confidence, abs=1e-5)
        if variant == "fusion":
            assert got.reliance is not None and expected.reliance is not None
            for channel in ("force", "us"):
                np.testing.assert_allclose(got.reliance[channel], expected.reliance[channel], atol=1e-5)

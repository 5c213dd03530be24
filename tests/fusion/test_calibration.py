"""Temperature scaling and expected calibration error on synthetic predictions with known calibration."""

from __future__ import annotations

import numpy as np
import pytest

from spinefuse.fusion.calibration import (
    expected_calibration_error,
    fit_temperature,
    reliability_bins,
    softmax,
)


def _sample(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    cum = probs.cumsum(axis=0)
    u = rng.random(probs.shape[1])
    return np.minimum((u[None, :] > cum).sum(axis=0), probs.shape[0] - 1)


@pytest.mark.parametrize("true_t", [0.5, 2.5])
def test_fit_temperature_recovers_a_known_temperature(true_t: float) -> None:
    rng = np.random.default_rng(0)
    logits = rng.normal(0.0, 3.0, size=(7, 20000))
    targets = _sample(softmax(logits, true_t), rng)  # the classes really follow softmax(logits / T)
    fitted = fit_temperature(logits, targets)
    assert fitted == pytest.approx(true_t, rel=0.10)
    # and the fitted temperature lowers the ECE of the max-probability predictions
    before = softmax(logits)
    after = softmax(logits, fitted)
    correct = before.argmax(axis=0) == targets
    assert expected_calibration_error(after.max(axis=0), correct) < expected_calibration_error(
        before.max(axis=0), correct
    )


def test_fit_temperature_ignores_unlabelled_samples() -> None:
    logits = np.array([[2.0, 0.0, 5.0], [0.0, 2.0, 0.0]])
    assert fit_temperature(logits, np.array([-100, -100, -100])) == 1.0
    t = fit_temperature(logits, np.array([0, 1, -100]))
    assert t == pytest.approx(fit_temperature(logits[:, :2], np.array([0, 1])))
    with pytest.raises(ValueError, match="one target per column"):
        fit_temperature(logits, np.array([0, 1]))


def test_ece_of_a_perfectly_calibrated_set_is_about_zero() -> None:
    rng = np.random.default_rng(1)
    confidence = rng.uniform(0.0, 1.0, 200_000)
    correct = rng.random(confidence.size) < confidence  # right exactly as often as it says
    assert expected_calibration_error(confidence, correct) < 0.01


def test_ece_of_an_overconfident_set_is_large() -> None:
    rng = np.random.default_rng(2)
    confidence = rng.uniform(0.85, 1.0, 50_000)
    correct = rng.random(confidence.size) < confidence - 0.3  # says 0.9, is right 0.6 of the time
    ece = expected_calibration_error(confidence, correct)
    assert ece > 0.1 and ece == pytest.approx(0.3, abs=0.02)


def test_reliability_bins_by_hand() -> None:
    bins = reliability_bins([0.0, 0.05, 0.5, 0.95, 1.0], [False, True, True, True, False], n_bins=2)
    assert bins.counts.tolist() == [3, 2]  # 0.5 belongs to (0, 0.5]; 0 to the first bin
    assert bins.confidence == pytest.approx([0.55 / 3, 0.975])
    assert bins.accuracy == pytest.approx([2 / 3, 0.5])
    assert bins.ece == pytest.approx((3 * abs(2 / 3 - 0.55 / 3) + 2 * abs(0.5 - 0.975)) / 5)
    empty = reliability_bins([], [], n_bins=15)
    assert empty.ece == 0.0 and np.all(np.isnan(empty.accuracy)) and len(empty.edges) == 16
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        reliability_bins([1.5], [True])

"""Scoring a localiser on held-out sequences: decoded and raw scores, calibration record, abstentions."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spinefuse.fusion.calibration import expected_calibration_error
from spinefuse.fusion.localiser import LocaliseConfig, Localiser
from spinefuse.fusion.sequence import make_sequence
from spinefuse.io import Labels, LevelSegment
from spinefuse.models.checkpoint import Calibration, LocaliserSidecar
from spinefuse.train.reliability import CalibrationRecord, evaluate_localiser, reliability_figure


def two_levels_network(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """L5 (logit 4) where force is 1, a weak L4 (logit 1.2) where the US is 1, gap (logit 1) elsewhere."""
    logits = np.zeros((x.shape[0], 7, x.shape[2]), dtype=np.float32)
    logits[:, 1] = 8.0 * (x[:, 0] - 0.5)
    logits[:, 2] = 1.2 * x[:, 1]
    logits[:, 6] = (1.0 - x[:, 0]) * (1.0 - x[:, 1])
    return logits[None]


def _sequence() -> Any:
    x = np.arange(120, dtype=np.float64)
    force, us = np.zeros(120), np.zeros(120)
    force[20:40] = 1.0
    us[60:80] = 1.0
    labels = Labels(levels=(LevelSegment("L5", 19.5, 39.5), LevelSegment("L4", 59.5, 79.5)))
    return make_sequence("s", "S", x, force, us, np.ones(120, dtype=bool), labels)


def _softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max())
    return e / e.sum()


def test_evaluation_scores_decoded_and_raw_and_records_calibration() -> None:
    side = LocaliserSidecar("fusion", {}, calibration=Calibration(2.0))
    result = evaluate_localiser(Localiser(two_levels_network, "fusion", side, "", Path("x")), [_sequence()])
    decoded, raw = result.scores[0], result.raw_scores[0]
    # L4 overlaps its label but its calibrated confidence is below 0.5: abstained, not found (raw: found)
    assert decoded.n_correct == 1 and decoded.n_abstained == 1 and raw.n_correct == 2
    # the raw argmax calls the sacrum and the end of the scan a gap: frame accuracy 50 %; decoded, the
    # sacrum is background (the gap cannot precede L5), only the end (40 samples) stays a gap
    assert raw.frame_accuracy == pytest.approx(50.0) and decoded.frame_accuracy == pytest.approx(
        100 * 80 / 120
    )
    rec = result.calibration
    assert rec.temperature == 2.0 and rec.sample_correct.sum() == 60 and rec.sample_correct.size == 120
    l5_t1 = _softmax(np.array([0, 4, 0, 0, 0, 0, 0.0]))[1]
    l4_t2 = _softmax(np.array([0, -2, 0.6, 0, 0, 0, 0.0]))[2]
    assert rec.level_before == pytest.approx([l5_t1, _softmax(np.array([0, -4, 1.2, 0, 0, 0, 0.0]))[2]])
    assert rec.level_after == pytest.approx([_softmax(np.array([0, 2, 0, 0, 0, 0, 0.0]))[1], l4_t2])
    assert rec.level_correct.tolist() == [True, True] and rec.level_abstained.tolist() == [False, True]
    summary = rec.summary()
    assert (summary["abstained"], summary["abstained_correct"], summary["confident_wrong"]) == (1, 1, 0)
    assert summary["ece_level_after"] == pytest.approx(expected_calibration_error(rec.level_after, [1, 1]))
    assert summary["ece_level_after"] > summary["ece_level_before"]  # softening right answers costs here
    assert summary["ece_sample_before"] == pytest.approx(
        expected_calibration_error(rec.sample_before, rec.sample_correct)
    )


def test_records_pool_and_draw() -> None:
    result = evaluate_localiser(
        Localiser(two_levels_network, "fusion", LocaliserSidecar("fusion", {}), "", Path("x")),
        [_sequence()],
        LocaliseConfig.preset("raw"),
    )
    rec = result.calibration
    assert rec.temperature == 1.0 and np.array_equal(rec.sample_before, rec.sample_after)
    assert result.scores[0].n_correct == result.raw_scores[0].n_correct
    pooled = CalibrationRecord.concat([rec, rec])
    assert pooled.sample_correct.size == 2 * rec.sample_correct.size
    assert pooled.bins("level", "after").ece == pytest.approx(rec.bins("level", "after").ece)
    fig = reliability_figure({"Fusion": rec, "Force": pooled}, simulated=True)
    assert len(fig.axes) == 4 and fig.axes[0].get_title().startswith("Fusion, per sample")
    with pytest.raises(ValueError, match="no calibration records"):
        CalibrationRecord.concat([])

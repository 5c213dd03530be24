"""Fusion designs: the pooling arithmetic, local reliability and the bundle.json record."""

from __future__ import annotations

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.fusion.designs import (
    FusionDesign,
    fuse,
    gate_of,
    pool_gated,
    pool_late,
    reliability,
)


def _posterior(classes: list[int], sharp: float = 0.9, n_classes: int = 7) -> np.ndarray:
    p = np.full((n_classes, len(classes)), (1 - sharp) / (n_classes - 1))
    p[classes, np.arange(len(classes))] = sharp
    return p


def test_late_pool_with_one_weight_zero_is_the_other_posterior() -> None:
    p_force, p_us = _posterior([1, 1, 6, 2]), _posterior([3, 3, 3, 3], 0.5)
    assert np.allclose(pool_late(p_force, p_us, (1.0, 0.0)), p_force)
    assert np.allclose(pool_late(p_force, p_us, (0.0, 1.0)), p_us)


def test_late_pool_multiplies_the_posteriors() -> None:
    p_force = np.array([[0.8], [0.2]])
    p_us = np.array([[0.4], [0.6]])
    # 0.8·0.4 = 0.32 against 0.2·0.6 = 0.12
    assert pool_late(p_force, p_us, (1.0, 1.0))[:, 0] == pytest.approx([0.32 / 0.44, 0.12 / 0.44])
    # halving the US weight: 0.8·√0.4 against 0.2·√0.6
    a, b = 0.8 * np.sqrt(0.4), 0.2 * np.sqrt(0.6)
    assert pool_late(p_force, p_us, (1.0, 0.5))[:, 0] == pytest.approx([a / (a + b), b / (a + b)])


def test_reliability_is_one_for_certainty_and_zero_for_uniform() -> None:
    positions = np.arange(6, dtype=np.float64)
    certain = np.eye(7)[:, [0, 1, 2, 3, 4, 5]]
    uniform = np.full((7, 6), 1 / 7)
    assert reliability(certain, positions, window_mm=0.0) == pytest.approx(np.ones(6), abs=1e-4)
    assert reliability(uniform, positions, window_mm=0.0) == pytest.approx(np.zeros(6), abs=1e-9)
    # a 3-mm window on a 1-mm grid averages each sample with its two neighbours (two at the edges)
    mixed = np.concatenate([certain[:, :3], uniform[:, :3]], axis=1)
    r = reliability(mixed, positions, window_mm=3.0)
    assert r[2] == pytest.approx(2 / 3, abs=1e-4) and r[3] == pytest.approx(1 / 3, abs=1e-4)
    assert r[0] == pytest.approx(1.0, abs=1e-4) and r[5] == pytest.approx(0.0, abs=1e-9)


def test_the_gate_follows_the_more_reliable_posterior() -> None:
    g = gate_of(np.array([1.0, 0.0, 0.5]), np.array([0.0, 1.0, 0.5]), (0.0, 10.0))
    assert g[0] > 0.99 and g[1] < 0.01 and g[2] == pytest.approx(0.5)
    p_force, p_us = _posterior([1, 1, 1]), _posterior([2, 2, 2])
    mixed = pool_gated(p_force, p_us, g)
    assert mixed.argmax(axis=0).tolist() == [1, 2, 1]
    assert np.allclose(mixed.sum(axis=0), 1.0)


def test_fuse_runs_only_pooling_designs() -> None:
    p = _posterior([1, 2, 3])
    positions = np.arange(3, dtype=np.float64)
    assert np.allclose(fuse(FusionDesign("late", weights=(1.0, 0.0)), p, _posterior([4, 4, 4]), positions), p)
    with pytest.raises(ConfigError, match="own network"):
        fuse(FusionDesign("early"), p, p, positions)


def test_design_record_round_trips_and_rejects_unknown_names() -> None:
    design = FusionDesign("gated", gate=(-1.5, 8.0), validation={"sessions": ["a"]})
    assert FusionDesign.from_dict(design.to_dict()) == design
    assert FusionDesign.from_dict(None) == FusionDesign("early")
    assert design.pools and not FusionDesign("early-dropout").pools
    with pytest.raises(ConfigError, match="unknown fusion design"):
        FusionDesign("average")  # type: ignore[arg-type]

"""Facet planes from per-frame probabilities, their errors and the paper's table, on hand-built cases."""

from __future__ import annotations

import numpy as np
import pytest

from spinefuse.errors import ConfigError, SignalError
from spinefuse.facet.evaluate import (
    PAPER_FACETS,
    DetectedPlane,
    chance_errors,
    detect_facet_planes,
    facet_errors,
    facet_table,
    first_side_of,
    labelled_positions,
)
from spinefuse.io import FacetPlane


def _bumps(s: np.ndarray, *centres_heights: tuple[float, float], width: float = 1.5) -> np.ndarray:
    p = np.full(s.shape, 0.01)
    for c, h in centres_heights:
        p = np.maximum(p, h * np.exp(-0.5 * ((s - c) / width) ** 2))
    return p


def test_two_clear_peaks_give_their_exact_positions() -> None:
    s = np.arange(0.0, 70.0, 0.5)
    p = _bumps(s, (18.5, 0.9), (51.0, 0.8))
    planes = detect_facet_planes(s, p, min_separation_mm=15.0)
    assert planes["right"] == DetectedPlane("right", 18.5, pytest.approx(0.9), 37)
    assert planes["left"].position_mm == 51.0 and planes["left"].index == 102
    # the more probable peak may be either side: sides follow the positions, not the ranking
    swapped = detect_facet_planes(s, _bumps(s, (18.5, 0.6), (51.0, 0.95)), 15.0)
    assert (swapped["right"].position_mm, swapped["left"].position_mm) == (18.5, 51.0)
    # a left-to-right sweep crosses the left facet first
    mirrored = detect_facet_planes(s, p, 15.0, first_side="left")
    assert (mirrored["left"].position_mm, mirrored["right"].position_mm) == (18.5, 51.0)


def test_the_second_plane_is_the_next_peak_beyond_the_separation() -> None:
    s = np.arange(0.0, 60.0, 1.0)
    p = np.full(60, 0.05)
    p[20], p[21], p[22] = 0.97, 0.96, 0.90  # the two highest samples are neighbours (one facet)
    p[30] = 0.50  # a peak, but only 10 mm from the first: too close
    p[45] = 0.70  # the other facet
    p[40] = 0.20  # a lower peak beyond the separation
    planes = detect_facet_planes(s, p, min_separation_mm=12.0)
    assert planes["right"].position_mm == 20.0
    assert planes["left"].position_mm == 45.0 and planes["left"].probability == 0.70
    # with the shoulders of one broad peak beyond the separation, a real peak still wins over them
    broad = _bumps(s, (20.0, 0.95), width=10.0) + _bumps(s, (50.0, 0.25), width=1.0)
    assert detect_facet_planes(s, broad, 15.0)["left"].position_mm == 50.0


def test_positions_out_of_order_and_non_finite_samples() -> None:
    s = np.array([0.0, 5.0, np.nan, 10.0, 40.0, 35.0, 30.0])
    p = np.array([0.1, 0.2, 0.99, 0.9, 0.1, 0.8, 0.3])
    planes = detect_facet_planes(s, p, 15.0)
    assert planes["right"].position_mm == 10.0 and planes["right"].index == 3
    assert planes["left"].position_mm == 35.0 and planes["left"].index == 5
    with pytest.raises(SignalError, match="minimum separation"):
        detect_facet_planes([0.0, 1.0, 2.0], [0.1, 0.9, 0.2], 15.0)
    with pytest.raises(ConfigError, match="positive"):
        detect_facet_planes(s, p, 0.0)
    with pytest.raises(ConfigError, match="left' or 'right"):
        detect_facet_planes(s, p, 15.0, first_side="up")


def test_errors_against_the_labels_are_exact() -> None:
    planes = {
        "right": DetectedPlane("right", 18.25, 0.9, 10),
        "left": DetectedPlane("left", 53.125, 0.8, 50),
    }
    labels = [
        FacetPlane("L3", "right", position_mm=19.535),
        FacetPlane("L3", "left", position_mm=50.465),
        FacetPlane("L4", "left", position_mm=60.0),
    ]
    errors = facet_errors(planes, labels, level="L3")
    assert errors["right"] == pytest.approx(1.285, abs=1e-9)
    assert errors["left"] == pytest.approx(2.66, abs=1e-9)
    assert facet_errors({"left": 40.0}, {"left": 50.465, "right": 1.0}) == {
        "left": pytest.approx(10.465, abs=1e-9)
    }
    with pytest.raises(ConfigError, match="left facet plane twice"):
        labelled_positions(labels)
    assert labelled_positions([FacetPlane("L3", "right", t_ns=5)]) == {}  # no position: convert t_ns first


def test_table_counts_and_mean_std_within_and_beyond() -> None:
    table = facet_table([1.0, 2.0, 3.0, 8.0])
    assert (table.n, table.within, table.beyond) == (4, 3, 1)
    assert table.within_mean_mm == pytest.approx(2.0, abs=1e-12)
    assert table.within_std_mm == pytest.approx(float(np.std([1.0, 2.0, 3.0])), abs=1e-12)  # 0.8165 (ddof 0)
    assert table.beyond_mean_mm == 8.0 and table.beyond_std_mm == 0.0
    assert facet_table([1.0, 2.0, 3.0], ddof=1).within_std_mm == pytest.approx(1.0)
    assert facet_table([5.0]).within == 0  # "< 5 mm is clinically effective": 5 mm itself is beyond
    empty = facet_table([])
    assert empty.n == 0 and empty.within_mean_mm is None and empty.beyond_std_mm is None
    text = table.markdown()
    assert "| within 5 mm | 3/4 | 2.00 ± 0.82 | 37/40 | 2.08 ± 2.63 |" in text
    assert "| beyond 5 mm | 1/4 | 8.00 ± 0.00 | 3/40 | 8.43 ± 8.98 |" in text
    assert PAPER_FACETS.within + PAPER_FACETS.beyond == PAPER_FACETS.n == 40


def test_chance_errors_of_random_probabilities() -> None:
    s = np.arange(0.0, 70.0, 0.25)
    errors = chance_errors(s, {"right": 19.5, "left": 50.5}, 15.0, draws=100, seed=1)
    assert len(errors) == 200 and all(0.0 <= e <= 70.0 for e in errors)
    assert chance_errors(s, {"right": 19.5, "left": 50.5}, 15.0, draws=100, seed=1) == errors
    assert 8.0 < float(np.mean(errors)) < 30.0  # far worse than the paper's ~2 mm


def test_side_convention_from_the_scan_direction() -> None:
    assert first_side_of("right to left (lateral)") == "right"
    assert first_side_of("Left to right") == "left"
    assert first_side_of(None) == "right"

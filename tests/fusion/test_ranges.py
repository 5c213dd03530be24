"""Trained ranges: measured on sessions, kept in bundle.json, and warned about outside them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.fusion.ranges import (
    RangeCheckConfig,
    ScanFigures,
    TrainedRanges,
    label_spacing_mm,
    range_warnings,
    ranges_of_sessions,
    scan_figures,
)
from spinefuse.io import Labels, open_session
from spinefuse.io.session import LevelSegment
from spinefuse.signals.quality import check_signal, dominant_period
from spinefuse.signals.session import session_signals

TRAINED = TrainedRanges(
    vertebral_period_mm=(32.0, 40.0),
    speed_mm_s=(20.0, 20.0),
    frame_width_px=(128.0, 128.0),
    frame_height_px=(96.0, 96.0),
    scan_length_mm=(200.0, 240.0),
    n_sessions=4,
)


def test_label_spacing_is_the_median_centre_distance() -> None:
    labels = Labels(
        levels=(
            LevelSegment("S1", 0.0, 20.0),
            LevelSegment("L5", 30.0, 40.0),  # centre 35
            LevelSegment("L4", 48.0, 58.0),  # 53: 18
            LevelSegment("L3", 66.0, 76.0),  # 71: 18
            LevelSegment("L2", 90.0, 100.0),  # 95: 24
        )
    )
    assert label_spacing_mm(labels) == pytest.approx(18.0)
    assert label_spacing_mm(Labels(levels=(LevelSegment("L5", 30.0, 40.0),))) is None
    assert label_spacing_mm(Labels(levels=(LevelSegment("L5"), LevelSegment("L4")))) is None  # no mm extents
    assert label_spacing_mm(None) is None


def test_scan_figures_of_a_simulated_session(labelled_session: Path) -> None:
    session = open_session(labelled_session)
    figures = scan_figures(session)
    assert figures.period_source == "labels"
    assert figures.vertebral_period_mm == pytest.approx(label_spacing_mm(session.labels))
    assert 30.0 < (figures.vertebral_period_mm or 0) < 45.0  # the simulator's adult spacing
    assert figures.speed_mm_s == pytest.approx(20.0, rel=0.03)  # the protocol's 20 mm/s
    assert (figures.frame_width_px, figures.frame_height_px) == (48.0, 36.0)
    assert figures.scan_length_mm is not None and 150.0 < figures.scan_length_mm < 300.0
    given = scan_figures(session, period_mm=18.0, period_source="force")
    assert (given.vertebral_period_mm, given.period_source) == (18.0, "force")
    ranges = ranges_of_sessions([labelled_session, labelled_session])
    assert ranges.n_sessions == 2 and ranges.frame_width_px == (48.0, 48.0)
    assert ranges.vertebral_period_mm == (figures.vertebral_period_mm, figures.vertebral_period_mm)


def test_scan_figures_take_the_axis_and_the_speed_the_signals_carry(
    labelled_session: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    session = open_session(labelled_session)
    signals = session_signals(session, None)
    alone = scan_figures(session)
    assert signals.force is not None and alone.speed_mm_s is not None

    def refit(*_: object) -> None:
        raise AssertionError("the spine axis is fitted again")

    monkeypatch.setattr("spinefuse.fusion.ranges.fit_spine_axis", refit)
    assert scan_figures(session, signals) == alone  # the same figures, from what the signals hold
    assert scan_figures(session, signals).scan_length_mm == signals.axis.span_mm
    effective = signals.force.config["effective"]
    assert effective["cruise_speed_mm_s"] == alone.speed_mm_s
    slow = replace(
        signals.force, config=signals.force.config | {"effective": effective | {"cruise_speed_mm_s": 7.5}}
    )
    assert scan_figures(session, replace(signals, force=slow)).speed_mm_s == 7.5
    shorter = replace(signals, axis=replace(signals.axis, span_mm=123.0))
    assert scan_figures(session, shorter).scan_length_mm == 123.0
    assert scan_figures(session, replace(signals, force=None)).speed_mm_s == alone.speed_mm_s  # from the pose


def test_ranges_cover_the_figures_and_round_trip() -> None:
    ranges = TrainedRanges.covering(
        [
            ScanFigures(34.0, 20.1, 128.0, 96.0, 210.0, "labels"),
            ScanFigures(38.5, 19.8, 128.0, 96.0, 230.0, "labels"),
            ScanFigures(None, 20.0, None, None, 220.0),  # no labels, a probability stream
        ]
    )
    assert ranges.vertebral_period_mm == (34.0, 38.5) and ranges.speed_mm_s == (19.8, 20.1)
    assert ranges.frame_width_px == (128.0, 128.0) and ranges.scan_length_mm == (210.0, 230.0)
    assert ranges.n_sessions == 3
    assert TrainedRanges.from_dict(ranges.to_dict()) == ranges
    assert TrainedRanges.covering([]).vertebral_period_mm is None
    with pytest.raises(ConfigError, match="unusable trained ranges"):
        TrainedRanges.from_dict({"speed_mm_s": [1.0]})


def test_an_18_mm_period_is_outside_the_trained_range() -> None:
    """The dominant period of a synthetic 18 mm vertebral signal (a phantom's spacing) is warned about."""
    s = np.arange(0.0, 221.0)
    quality = {"force": check_signal(0.5 + 0.4 * np.sin(2 * np.pi * s / 18.0), 1.0, "force")}
    period = dominant_period(quality)
    assert period is not None
    figures = ScanFigures(period[0], 20.0, 128.0, 96.0, 220.0, period[1])
    warnings = range_warnings(figures, TRAINED)
    assert len(warnings) == 1
    assert warnings[0].startswith(
        "vertebral period 18.0 mm (force) is outside the trained range 32.0–40.0 mm"
    )


def test_every_figure_outside_is_named_and_the_tolerance_holds() -> None:
    inside = ScanFigures(40.0 * 1.14, 20.0 * 0.86, 128.0, 96.0, 240.0)
    assert range_warnings(inside, TRAINED) == []
    outside = ScanFigures(26.0, 5.0, 800.0, 600.0, 290.0, "ultrasound")
    text = "\n".join(range_warnings(outside, TRAINED))
    assert "vertebral period 26.0 mm (ultrasound) is outside the trained range 32.0–40.0 mm" in text
    assert "scan speed 5.0 mm/s is outside the trained range 20.0 mm/s" in text
    assert "frame width 800 px is outside the trained range 128 px" in text
    assert "frame height 600 px" in text and "scan length 290.0 mm" in text
    assert len(range_warnings(outside, TRAINED, RangeCheckConfig(tolerance=10.0))) == 0
    assert range_warnings(ScanFigures(), TRAINED) == []  # nothing measured, nothing to say
    assert range_warnings(outside, None) == [
        "trained ranges unknown: the model bundle does not record the conditions it was trained on"
    ]
    with pytest.raises(ConfigError, match="tolerance"):
        RangeCheckConfig(tolerance=-0.1)

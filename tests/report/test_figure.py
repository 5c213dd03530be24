"""The result figure: what is drawn (segments, signals, reasons), and that it renders without pyplot."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure

from spinefuse.levels.scheme import LEVEL_CLASSES, cell_edges_mm, lumbar_extents
from spinefuse.report import figure_data, figure_png, result_figure
from spinefuse.report.colours import LEVEL_COLOURS
from spinefuse.results import Analysis


def _texts(fig: Figure) -> list[str]:
    return [t.get_text() for ax in fig.axes for t in [*ax.texts, ax.title]]


def test_figure_data_draws_the_predicted_and_labelled_levels(analysis: Analysis) -> None:
    data = figure_data(analysis)
    x = analysis.signals.grid.positions_mm
    assert np.array_equal(data["positions_mm"], x)
    assert analysis.signals.force is not None and analysis.signals.us is not None
    assert np.array_equal(data["force"], analysis.signals.force.values, equal_nan=True)
    assert np.array_equal(data["us"], analysis.signals.us.values, equal_nan=True)
    assert data["x_range_mm"] == (x[0] - 0.5, x[-1] + 0.5) and data["simulated"]
    assert analysis.labels is not None
    labelled = [(s["level"], s["start_mm"], s["end_mm"]) for s in data["labelled"]]
    assert labelled == lumbar_extents(analysis.labels) and len(labelled) == 5
    assert [m["variant"] for m in data["methods"]] == list(analysis.methods)
    edges = cell_edges_mm(x)
    for entry, method in zip(data["methods"], analysis.methods.values(), strict=True):
        assert entry["ran"] and entry["reason"] is None and entry["name"] == method.name
        segments = [(s["level"], s["start_mm"], s["end_mm"], s["centre_mm"]) for s in entry["segments"]]
        assert segments == [(lv.level, lv.start_mm, lv.end_mm, lv.centre_mm) for lv in method.levels]
        assert [s["confidence"] for s in entry["segments"]] == [lv.confidence for lv in method.levels]
        assert [s["abstained"] for s in entry["segments"]] == [lv.abstained for lv in method.levels]
        assert entry["truth"] == data["labelled"]
        # chosen runs plus the other runs are every sample predicted as a level class
        loc = method.localisation
        assert loc is not None
        covered = np.zeros(len(x), dtype=bool)
        for seg in entry["segments"] + entry["other_runs"]:
            inside = (x > seg["start_mm"]) & (x < seg["end_mm"])
            assert np.all(loc.classes[inside] == LEVEL_CLASSES[seg["level"]])
            assert seg["start_mm"] in edges and seg["end_mm"] in edges
            covered |= inside
        assert np.array_equal(covered, np.isin(loc.classes, list(LEVEL_CLASSES.values())))
    colours = {s["level"]: s["colour"] for m in data["methods"] for s in m["segments"] + m["truth"]}
    assert (
        colours == {level: LEVEL_COLOURS[level] for level in colours}
        and len(set(LEVEL_COLOURS.values())) == 5
    )


def test_result_figure_renders_one_row_per_method_on_agg(analysis: Analysis) -> None:
    fig = result_figure(analysis)
    assert isinstance(fig, Figure) and isinstance(fig.canvas, FigureCanvasAgg)
    assert len(fig.axes) == 1 + len(analysis.methods)
    assert fig.axes[-1].get_xlabel() == "position along the scan [mm]"
    assert [ax.get_ylabel() for ax in fig.axes[1:]] == [m.name for m in analysis.methods.values()]
    texts = _texts(fig)
    n_abstained = 0
    for ax, method in zip(fig.axes[1:], analysis.methods.values(), strict=True):
        names = [t.get_text() for t in ax.texts]  # found levels, abstained ones ('L4?'), the 5 labelled
        found = [lv.level for lv in method.levels if not lv.abstained]
        declined = [f"{lv.level}?" for lv in method.levels if lv.abstained]
        expected = [*found, *declined] or ["no level predicted"]
        assert names == [*expected, "L5", "L4", "L3", "L2", "L1"]
        n_abstained += len(declined)
    assert n_abstained > 0  # the fixture has abstained levels to draw
    for ax, entry in zip(fig.axes[1:], figure_data(analysis)["methods"], strict=True):
        # one bar per segment, each row's bars one collection: faint other runs, found, abstained, labelled
        found = [seg for seg in entry["segments"] if not seg["abstained"]]
        declined = [seg for seg in entry["segments"] if seg["abstained"]]
        rows = [row for row in (entry["other_runs"], found, declined, entry["truth"]) if row]
        assert [len(c.get_paths()) for c in ax.collections] == [len(row) for row in rows]
        for collection, row in zip(ax.collections, rows, strict=True):
            if row is declined:  # outlined in the level's colour, hatched, not filled
                assert collection.get_hatch() == "////" and len(collection.get_facecolors()) == 0
                colours = [tuple(np.round(c[:3], 3)) for c in collection.get_edgecolors()]
            else:
                assert not collection.get_hatch()
                colours = [tuple(np.round(c[:3], 3)) for c in collection.get_facecolors()]
            assert colours == [tuple(np.round(to_rgb(seg["colour"]), 3)) for seg in row]
    assert "S1-10N-40mms (SIMULATED)" in texts
    png = figure_png(analysis)
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000


def test_methods_not_run_show_their_reason(no_frames: Analysis) -> None:
    data = figure_data(no_frames)
    reason = no_frames.signals.missing["us"]
    assert data["us"] is None and data["force"] is not None and data["signal_missing"] == {"us": reason}
    by_variant = {m["variant"]: m for m in data["methods"]}
    assert by_variant["us"]["ran"] is False and by_variant["us"]["reason"] == reason
    assert by_variant["us"]["segments"] == [] and by_variant["us"]["truth"] == []
    assert by_variant["force"]["ran"] and by_variant["force"]["truth"] == data["labelled"]
    # fusion gives the force-only levels
    assert by_variant["fusion"]["ran"] and by_variant["fusion"]["segments"] == by_variant["force"]["segments"]
    texts = _texts(result_figure(no_frames))
    assert sum(f"not run: {reason}" == t for t in texts) == 1
    assert any(f"US signal missing: {reason}" in t for t in texts)


def test_unlabelled_figure_has_no_truth(unlabelled: Analysis) -> None:
    data = figure_data(unlabelled)
    assert data["labelled"] == [] and all(m["truth"] == [] for m in data["methods"])
    fig = result_figure(unlabelled)
    assert all("labelled" not in [t.get_text() for t in ax.get_yticklabels()] for ax in fig.axes)


def test_a_method_that_abstained_says_so(checked: Analysis) -> None:
    us = checked.methods["us"]
    assert us.abstained and us.reason is not None
    entry = next(m for m in figure_data(checked)["methods"] if m["variant"] == "us")
    assert entry["abstained"] and not entry["ran"] and entry["segments"] == []
    texts = _texts(result_figure(checked))
    assert f"abstained: {us.reason}" in texts and f"not run: {us.reason}" not in texts

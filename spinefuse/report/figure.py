"""The result figure, after the paper's: the force and ultrasound signals along the scan, then one row per
method with its predicted level extents (and the labelled ones beneath, when the session is labelled).

`figure_data` gives what is drawn (tests check it, not pixels); `result_figure` draws it on a
`matplotlib.figure.Figure` (`drawing.draw_figure`: the Agg canvas, without pyplot and without changing
matplotlib's backend).

Importing matplotlib takes about 0.4 s, more than half of a report's time in a fresh process: a cohort
worker imports `FIGURE_MODULES` in the background while the frames are scored (`spinefuse.imports`), and
`spinefuse analyze` has a helper process import it and draw the figure (`figure_process`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..levels.scheme import LEVEL_CLASSES, cell_edges_mm, lumbar_extents
from ..levels.segments import segments_from_classes
from ..notice import simulated_title
from .colours import LEVEL_COLOURS
from .document import session_name
from .drawing import FIGURE_MODULES, PNG_DPI, data_png, draw_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..results import Analysis, MethodResult

_LEVEL_OF_CLASS = {cls: name for name, cls in LEVEL_CLASSES.items()}
__all__ = ["FIGURE_MODULES", "PNG_DPI", "draw_figure", "figure_data", "figure_png", "result_figure"]


def _segment(level: str, start_mm: float, end_mm: float, **extra: Any) -> dict[str, Any]:
    return {
        "level": level,
        "start_mm": float(start_mm),
        "end_mm": float(end_mm),
        "centre_mm": (float(start_mm) + float(end_mm)) / 2.0,
        "colour": LEVEL_COLOURS[level],
        **extra,
    }


def _other_runs(method: MethodResult, edges: Any) -> list[dict[str, Any]]:
    """Runs of a level's class other than the one chosen as its prediction (drawn faint)."""
    loc = method.localisation
    if loc is None:
        return []
    out = []
    for seg in segments_from_classes(loc.classes):
        level = _LEVEL_OF_CLASS.get(seg.label)
        if level is None:
            continue
        chosen = loc.runs.get(level)
        if chosen is not None and (chosen.start, chosen.end) == (seg.start, seg.end):
            continue
        out.append(_segment(level, edges[seg.start], edges[seg.end]))
    return out


def figure_data(analysis: Analysis) -> dict[str, Any]:
    """What `result_figure` draws: signals on the grid [mm], labelled extents, and per method its predicted
    level segments (`segments`, one per predicted level: exactly `MethodResult.levels`, each with whether it
    was abstained), the other runs of level classes (`other_runs`), the labelled segments beneath (`truth`)
    or the reason it did not run. Abstained levels are drawn hatched and unfilled, named 'L4?', so that
    they cannot be taken for found ones."""
    x = analysis.signals.grid.positions_mm
    edges = cell_edges_mm(x)
    labelled = (
        [_segment(level, start, end) for level, start, end in lumbar_extents(analysis.labels)]
        if analysis.labels is not None
        else []
    )
    methods = []
    for m in analysis.methods.values():
        methods.append(
            {
                "variant": m.variant,
                "name": m.name,
                "ran": m.ran,
                "abstained": m.abstained,
                "reason": m.reason,
                "segments": [
                    _segment(
                        lv.level, lv.start_mm, lv.end_mm, confidence=lv.confidence, abstained=lv.abstained
                    )
                    for lv in m.levels
                ],
                "other_runs": _other_runs(m, edges),
                "truth": labelled if m.ran else [],
            }
        )
    sig = analysis.signals
    title = simulated_title(session_name(analysis), analysis.simulated)
    return {
        "title": title,
        "simulated": analysis.simulated,
        "positions_mm": x,
        "x_range_mm": (float(edges[0]), float(edges[-1])),
        "force": None if sig.force is None else sig.force.values,
        "us": None if sig.us is None else sig.us.values,
        "signal_missing": dict(sig.missing),
        "labelled": labelled,
        "methods": methods,
        "level_colours": dict(LEVEL_COLOURS),
    }


def result_figure(analysis: Analysis) -> Figure:
    """The result figure of `analysis` (see the module docstring)."""
    return draw_figure(figure_data(analysis))


def figure_png(analysis: Analysis, dpi: int = PNG_DPI) -> bytes:
    """`result_figure` as PNG bytes."""
    return data_png(figure_data(analysis), dpi)

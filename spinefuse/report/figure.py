"""The result figure, after the paper's: the force and ultrasound signals along the scan, then one row per
method with its predicted level extents (and the labelled ones beneath, when the session is labelled).

`figure_data` gives what is drawn (tests check it, not pixels); `result_figure` draws it on a
`matplotlib.figure.Figure` with the Agg canvas, without pyplot and without changing matplotlib's backend.

Importing matplotlib takes about 0.4 s, more than half of a report's time in a fresh process: `spinefuse
analyze` imports `FIGURE_MODULES` in the background while the frames are scored (`spinefuse.imports`), and
`result_figure` waits for that import before drawing.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

from ..imports import wait_for_imports
from ..levels.scheme import LEVEL_CLASSES, cell_edges_mm, lumbar_extents
from ..levels.segments import segments_from_classes
from ..notice import simulated_title
from .colours import LEVEL_COLOURS, SIGNAL_COLOURS
from .document import session_name

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..results import Analysis, MethodResult

_LEVEL_OF_CLASS = {cls: name for name, cls in LEVEL_CLASSES.items()}
PNG_DPI = 120
_SIGNAL_NAMES = {"force": "force", "us": "US"}
FIGURE_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.patches")
"""What `result_figure` imports: give them to `imports.import_in_background` (or `analyze_session`'s
`background_imports`) early, and their ~0.4 s import overlaps the analysis; `result_figure` waits for it."""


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


def _bars(ax: Any, segments: list[dict[str, Any]], y: tuple[float, float], alpha: float, names: bool) -> None:
    if not segments:
        return
    # one collection for the row's bars (drawn in the same order as one collection per bar would be)
    ax.broken_barh(
        [(seg["start_mm"], seg["end_mm"] - seg["start_mm"]) for seg in segments],
        y,
        facecolors=[seg["colour"] for seg in segments],
        alpha=alpha,
    )
    if names:
        for seg in segments:
            ax.text(
                seg["centre_mm"],
                y[0] + y[1] / 2,
                seg["level"],
                ha="center",
                va="center",
                fontsize=7,
                color="white",
                fontweight="bold",
                clip_on=True,
            )


ABSTAINED_HATCH = "////"


def _abstained_bars(ax: Any, segments: list[dict[str, Any]], y: tuple[float, float]) -> None:
    """Abstained levels: an outline in the level's colour, hatched, unfilled, named with a '?'."""
    if not segments:
        return
    ax.broken_barh(
        [(seg["start_mm"], seg["end_mm"] - seg["start_mm"]) for seg in segments],
        y,
        facecolors="none",
        edgecolors=[seg["colour"] for seg in segments],
        hatch=ABSTAINED_HATCH,
        linewidth=1.0,
    )
    for seg in segments:
        ax.text(
            seg["centre_mm"],
            y[0] + y[1] / 2,
            f"{seg['level']}?",
            ha="center",
            va="center",
            fontsize=7,
            color=seg["colour"],
            fontweight="bold",
            clip_on=True,
            bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.5},
        )


def result_figure(analysis: Analysis) -> Figure:
    """The result figure of `analysis` (see the module docstring)."""
    wait_for_imports(*FIGURE_MODULES)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    data = figure_data(analysis)
    methods = data["methods"]
    missing = [
        f"{_SIGNAL_NAMES.get(k, k)} signal missing: {why}" for k, why in data["signal_missing"].items()
    ]
    width_in, height_in = 10.0, 3.2 + 0.85 * len(methods)
    fig = Figure(figsize=(width_in, height_in))
    FigureCanvasAgg(fig)
    # A fixed layout (margins in inches) instead of matplotlib's constrained layout, which took about half
    # of the figure's time; the margins hold the method names, the title lines and the level legend.
    title_in = 0.12 + 0.17 * (1 + len(missing))
    left_in = 1.45 if any(m["truth"] for m in methods) else 0.85  # 'predicted' / 'labelled' ticks too
    axes = fig.subplots(
        1 + len(methods),
        1,
        sharex=True,
        squeeze=False,
        gridspec_kw={
            "height_ratios": [3.0] + [1.0] * len(methods),
            "left": left_in / width_in,
            "right": 1.0 - 0.15 / width_in,
            "top": 1.0 - title_in / height_in,
            "bottom": 0.8 / height_in,
            "hspace": 0.12,
        },
    )[:, 0]
    top = axes[0]
    for seg in data["labelled"]:
        top.axvspan(seg["start_mm"], seg["end_mm"], color=seg["colour"], alpha=0.15, lw=0)
        top.text(seg["centre_mm"], 1.08, seg["level"], ha="center", va="center", fontsize=8, clip_on=True)
    x = data["positions_mm"]
    if data["force"] is not None:
        top.plot(x, data["force"], color=SIGNAL_COLOURS["force"], lw=1.2, label="force signal")
    if data["us"] is not None:
        top.plot(x, data["us"], color=SIGNAL_COLOURS["us"], lw=1.2, label="US signal (vertebra probability)")
    if data["force"] is not None or data["us"] is not None:
        top.legend(loc="upper right", fontsize=7, ncols=2, frameon=False)
    top.set_ylim(-0.05, 1.35)
    top.set_yticks([0.0, 0.25, 0.5, 0.75, 1.0])
    top.set_ylabel("signal [0, 1]")
    top.set_title("\n".join([data["title"], *missing]), fontsize=9)
    for ax, m in zip(axes[1:], methods, strict=True):
        ax.set_ylim(0.0, 1.0)
        ax.set_yticks([])
        ax.set_ylabel(m["name"], rotation=0, ha="right", va="center")
        if not m["ran"]:
            ax.text(
                0.5,
                0.5,
                f"{'abstained' if m['abstained'] else 'not run'}: {m['reason']}",
                transform=ax.transAxes,
                ha="center",
                va="center",
                fontsize=8,
                color="0.3",
                wrap=True,
            )
            continue
        pred_y = (0.52, 0.43) if m["truth"] else (0.2, 0.6)
        _bars(ax, m["other_runs"], pred_y, 0.3, names=False)
        _bars(ax, [seg for seg in m["segments"] if not seg["abstained"]], pred_y, 0.9, names=True)
        _abstained_bars(ax, [seg for seg in m["segments"] if seg["abstained"]], pred_y)
        if not m["segments"]:
            mid = pred_y[0] + pred_y[1] / 2
            ax.text(
                0.5, mid, "no level predicted", transform=ax.get_yaxis_transform(), ha="center", fontsize=8
            )
        if m["truth"]:
            _bars(ax, m["truth"], (0.05, 0.43), 0.55, names=True)
            ax.set_yticks([0.735, 0.265], ["predicted", "labelled"], fontsize=7)
    axes[-1].set_xlabel("position along the scan [mm]")
    axes[0].set_xlim(*data["x_range_mm"])
    handles = [Patch(color=colour, label=level) for level, colour in LEVEL_COLOURS.items()]
    handles.append(
        Patch(facecolor="none", edgecolor="0.3", hatch=ABSTAINED_HATCH, label="abstained (L4?): not found")
    )
    fig.legend(
        handles=handles,
        loc="lower center",
        bbox_to_anchor=(0.5, 0.02 / height_in),
        ncols=len(handles),
        fontsize=8,
        frameon=False,
    )
    return fig


def figure_png(analysis: Analysis, dpi: int = PNG_DPI) -> bytes:
    """`result_figure` as PNG bytes."""
    buf = io.BytesIO()
    result_figure(analysis).savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()

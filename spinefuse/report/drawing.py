"""Drawing the result figure from `figure.figure_data`'s output with matplotlib (Agg canvas, no pyplot, the
backend left alone), and the helper process that draws it beside an analysis (`figure_process`).

This module imports only matplotlib and numpy on top of the standard library (and nothing else of
`spinefuse.report`), so that `python -m spinefuse.report.drawing` starts fast: it imports matplotlib, reads
`{"dpi": …, "data": …}` (JSON, the arrays as lists) on stdin, and writes levels.png on stdout.
"""

from __future__ import annotations

import io
import json
import sys
from typing import TYPE_CHECKING, Any

from ..imports import wait_for_imports
from .colours import LEVEL_COLOURS, SIGNAL_COLOURS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

PNG_DPI = 120
_SIGNAL_NAMES = {"force": "force", "us": "US"}
FIGURE_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.patches")
"""What `draw_figure` imports: give them to `imports.import_in_background` (or `analyze_session`'s
`background_imports`) early, and their ~0.4 s import overlaps the analysis; `draw_figure` waits for it."""
ARRAYS = ("positions_mm", "force", "us")
"""The keys of `figure_data` that hold numpy arrays (JSON lists on the helper's stdin)."""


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


def draw_figure(data: dict[str, Any]) -> Figure:
    """The result figure of `figure_data`'s output."""
    wait_for_imports(*FIGURE_MODULES)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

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


def data_png(data: dict[str, Any], dpi: int = PNG_DPI) -> bytes:
    """`draw_figure` as PNG bytes."""
    buf = io.BytesIO()
    draw_figure(data).savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _plain(value: Any) -> Any:
    """numpy scalars and arrays elsewhere in the data as JSON values."""
    import numpy as np

    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    raise TypeError(f"cannot send {type(value).__name__} to the figure helper")


def encode_request(data: dict[str, Any], dpi: int) -> bytes:
    """`figure_data`'s output and the dpi as a request to the helper (`decode_request` reads it)."""
    doc = {k: (v.tolist() if k in ARRAYS and v is not None else v) for k, v in data.items()}
    return json.dumps({"dpi": dpi, "data": doc}, default=_plain).encode()


def decode_request(raw: bytes) -> tuple[dict[str, Any], int]:
    """The figure data and dpi of a request to the helper (`encode_request`)."""
    import numpy as np

    doc = json.loads(raw)
    data = {
        k: (np.asarray(v, dtype=np.float64) if k in ARRAYS and v is not None else v)
        for k, v in doc["data"].items()
    }
    return data, int(doc["dpi"])


def main() -> int:
    """The helper: import matplotlib, then draw the figure read from stdin onto stdout as PNG."""
    import importlib

    for name in FIGURE_MODULES:
        importlib.import_module(name)
    data, dpi = decode_request(sys.stdin.buffer.read())
    sys.stdout.buffer.write(data_png(data, dpi))
    sys.stdout.buffer.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Per-session figures from a cohort run (`run_cohort`'s ``OUT/sessions/<id>/report.json``): the signals and
labels of a good, a noisy-US and a noisy-force case, and each method's predicted levels against the labelled
ones for those sessions.

Cases are chosen by the conditions recorded in the session metadata (`extra.corruptions` of simulated
sessions): noisy US = lowest bone visibility / coupling and most device noise; noisy force = most
subject-motion events and muscularity; good = the least of both. Every caption says which were chosen and
why (`studies.fusion.describe_conditions`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SpinefuseError
from ..log import logger
from ..report.reader import LabelledLevel, LevelRecord, ReportDocument, read_report
from ..studies.fusion import describe_conditions
from .result import FigureResult, sim_prefix
from .style import LEVEL_COLOURS, METHOD_COLOURS, SIGNAL_COLOURS, mark_simulated, new_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

CASES = ("good", "noisy US", "noisy force")
METHOD_ORDER = ("force", "us", "fusion")
Cases = dict[str, tuple[ReportDocument, str]]
"""Per case, the session's report and why it was chosen."""


def load_reports(cohort_dir: str | Path, unreadable: list[str] | None = None) -> list[ReportDocument]:
    """Every session's report.json under ``cohort_dir/sessions`` (sorted by session id), typed
    (`report.reader`). One that cannot be read is skipped with a warning in the log, and what was wrong
    with it is appended to `unreadable`."""
    root = Path(cohort_dir) / "sessions"
    out = []
    for path in sorted(root.glob("*/report.json")) if root.is_dir() else []:
        try:
            out.append(read_report(path))
        except SpinefuseError as exc:
            logger.warning("figures: skipped %s", exc)
            if unreadable is not None:
                unreadable.append(str(exc))
    return out


def _corruptions(report: ReportDocument) -> dict[str, Any]:
    extra = report.metadata.get("extra")
    c = extra.get("corruptions") if isinstance(extra, dict) else None
    return c if isinstance(c, dict) else {}


def us_noise(report: ReportDocument) -> float:
    """How much the ultrasound was up against: (1 − visibility) + (1 − coupling) + device noise."""
    c = _corruptions(report)
    return (
        (1.0 - float(c.get("visibility", 1.0)))
        + (1.0 - float(c.get("coupling", 1.0)))
        + float(c.get("device_noise", 0.0))
    )


def force_noise(report: ReportDocument) -> float:
    """How much the force was up against: subject-motion events + 2 × the muscularity boost."""
    c = _corruptions(report)
    motion = c.get("motion")
    events = motion.get("events", 0) if isinstance(motion, dict) else 0
    return float(events) + 2.0 * float(c.get("muscularity_boost", 0.0))


def conditions(report: ReportDocument) -> str:
    return describe_conditions(dict(report.metadata))


def choose_cases(reports: list[ReportDocument]) -> Cases:
    """A good, a noisy-US and a noisy-force session (labelled ones first), each with why it was chosen."""
    pool = [r for r in reports if r.labelled] or list(reports)
    if not pool:
        return {}
    chosen: Cases = {}
    used: set[str] = set()

    def pick(case: str, key: Callable[[ReportDocument], tuple[float, float]], why: str) -> None:
        free = [r for r in pool if r.session_id not in used] or pool
        best = max(free, key=key)
        used.add(best.session_id)
        chosen[case] = (best, why)

    pick("noisy US", lambda r: (us_noise(r), -force_noise(r)), "the worst ultrasound conditions")
    pick("noisy force", lambda r: (force_noise(r), -us_noise(r)), "the worst force conditions")
    pick("good", lambda r: (-(us_noise(r) + force_noise(r)), 0), "the least corrupted signals")
    for case, (report, why) in list(chosen.items()):
        noise = us_noise(report) if case == "noisy US" else force_noise(report)
        if case != "good" and noise <= 0:
            why += " (no session in the results has this corruption: the least clean one is shown)"
        chosen[case] = (report, f"{why}: {conditions(report)}")
    return {case: chosen[case] for case in CASES if case in chosen}


def _lumbar(report: ReportDocument) -> list[dict[str, Any]]:
    return [_extent(lv) for lv in report.labels if lv.level in LEVEL_COLOURS]


def _extent(level: LabelledLevel | LevelRecord) -> dict[str, Any]:
    """A level's name and extent along the scan [mm], as the figures' data give it."""
    return {"level": level.level, "start_mm": level.start_mm, "end_mm": level.end_mm}


def _values(signal: tuple[float, ...] | None) -> list[float] | None:
    return None if signal is None else list(signal)


def _panels(cases: Cases, panel_in: float, margin_in: float) -> tuple[Figure, Any]:
    """A figure with one panel per case, `panel_in` high each plus `margin_in` [in], and its axes."""
    fig = new_figure(7.0, panel_in * len(cases) + margin_in)
    return fig, np.atleast_1d(fig.subplots(len(cases), 1, sharex=False))


def _case(ax: Any, case: str, report: ReportDocument, why: str, **plotted: Any) -> dict[str, Any]:
    """Title the case's panel; its entry in the figure's data: the session, why it was chosen, `plotted`."""
    ax.set_title(f"{case}: {report.session_id}", loc="left")
    return {"session_id": report.session_id, "why": why, **plotted}


def _result(
    name: str, what: str, cases: Cases, fig: Figure, xlabel: str, data: dict[str, Any]
) -> FigureResult:
    """The figure of `cases` finished: its x label, the SIMULATED mark and a caption saying `what` it shows
    and which sessions were chosen and why."""
    simulated = all(r.simulated for r, _ in cases.values())
    fig.axes[-1].set_xlabel(xlabel)
    mark_simulated(fig, simulated)
    chosen = "; ".join(f"{case}: {r.session_id}, chosen for {why}" for case, (r, why) in cases.items())
    return FigureResult(name, f"{sim_prefix(simulated)}{what} — {chosen}.", fig, data, simulated=simulated)


def figure_signals(cases: Cases) -> FigureResult:
    """Force and US signals along the scan with the labelled level extents, one panel per case."""
    fig, axes = _panels(cases, 1.9, 0.4)
    data: dict[str, Any] = {"cases": {}}
    for ax, (case, (report, why)) in zip(axes, cases.items(), strict=True):
        x = list(report.signals.positions_mm)
        force, us = _values(report.signals.force), _values(report.signals.us)
        labelled = _lumbar(report)
        for lv in labelled:
            ax.axvspan(lv["start_mm"], lv["end_mm"], color=LEVEL_COLOURS[lv["level"]], alpha=0.18, lw=0)
            ax.text((lv["start_mm"] + lv["end_mm"]) / 2, 1.04, lv["level"], ha="center", fontsize=7)
        if force is not None:
            ax.plot(x, force, color=SIGNAL_COLOURS["force"], label="force")
        if us is not None:
            ax.plot(x, us, color=SIGNAL_COLOURS["us"], label="US")
        ax.set_ylim(-0.05, 1.15)
        ax.set_ylabel("normalised")
        ax.legend(loc="upper right", ncol=2)
        data["cases"][case] = _case(
            ax, case, report, why, positions_mm=x, force=force, us=us, labelled=labelled
        )
    what = (
        "Force and ultrasound signals (normalised, on the spatial grid) with the labelled lumbar levels "
        "for three sessions of the cohort run"
    )
    xlabel = "position along the scan [mm] (shaded: labelled levels)"
    return _result("signals_cases", what, cases, fig, xlabel, data)


def figure_predictions(cases: Cases) -> FigureResult:
    """Per case, one row per method with its predicted level extents above the labelled ones."""
    fig, axes = _panels(cases, 1.6, 0.5)
    data: dict[str, Any] = {"cases": {}}
    for ax, (case, (report, why)) in zip(axes, cases.items(), strict=True):
        methods = report.methods
        labelled = _lumbar(report)
        rows: dict[str, Any] = {}
        names = [v for v in METHOD_ORDER if v in methods] + [v for v in methods if v not in METHOD_ORDER]
        for k, variant in enumerate(names):
            m = methods[variant]
            y = len(names) - k
            segs = [_extent(lv) for lv in m.levels]
            for seg in segs:
                ax.broken_barh(
                    [(seg["start_mm"], seg["end_mm"] - seg["start_mm"])],
                    (y - 0.35, 0.7),
                    color=LEVEL_COLOURS.get(seg["level"], "0.5"),
                )
            scores = m.scores
            rows[variant] = {
                "name": m.name,
                "ran": m.ran,
                "segments": segs,
                "n_correct": None if scores is None else scores.n_correct,
                "n_levels": None if scores is None else scores.n_levels,
            }
            label = m.name
            if scores is not None:
                label += f" {scores.n_correct}/{scores.n_levels}"
            ax.text(
                -0.01,
                y,
                label,
                ha="right",
                va="center",
                transform=ax.get_yaxis_transform(),
                fontsize=7,
                color=METHOD_COLOURS.get(variant, "k"),
            )
        for lv in labelled:
            ax.broken_barh(
                [(lv["start_mm"], lv["end_mm"] - lv["start_mm"])],
                (-0.35, 0.7),
                color=LEVEL_COLOURS[lv["level"]],
                alpha=0.6,
            )
            ax.text((lv["start_mm"] + lv["end_mm"]) / 2, 0, lv["level"], ha="center", va="center", fontsize=6)
        ax.text(-0.01, 0, "labelled", ha="right", va="center", transform=ax.get_yaxis_transform(), fontsize=7)
        ax.set_yticks([])
        ax.set_ylim(-0.6, len(names) + 0.6)
        data["cases"][case] = _case(ax, case, report, why, methods=rows, labelled=labelled)
    what = (
        "Predicted level extents of each method (force only, US only, fusion; correct/labelled levels "
        "beside the name) above the labelled extents, for the sessions of the signals figure"
    )
    return _result("predictions_cases", what, cases, fig, "position along the scan [mm]", data)

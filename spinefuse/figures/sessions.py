"""Per-session figures from a cohort run (`run_cohort`'s ``OUT/sessions/<id>/report.json``): the signals and
labels of a good, a noisy-US and a noisy-force case, and each method's predicted levels against the labelled
ones for those sessions.

Cases are chosen by the conditions recorded in the session metadata (`extra.corruptions` of simulated
sessions): noisy US = lowest bone visibility / coupling and most device noise; noisy force = most
subject-motion events and muscularity; good = the least of both. Every caption says which were chosen and
why (`studies.fusion.describe_conditions`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DocumentError
from ..fsutil import read_json
from ..log import logger
from ..studies.fusion import describe_conditions
from .result import FigureResult, sim_prefix
from .style import LEVEL_COLOURS, METHOD_COLOURS, SIGNAL_COLOURS, mark_simulated, new_figure

CASES = ("good", "noisy US", "noisy force")
METHOD_ORDER = ("force", "us", "fusion")


def load_reports(cohort_dir: str | Path, unreadable: list[str] | None = None) -> list[dict[str, Any]]:
    """Every session's report.json under ``cohort_dir/sessions`` (sorted by session id). One that cannot
    be read is skipped with a warning in the log, and what was wrong with it is appended to `unreadable`."""
    root = Path(cohort_dir) / "sessions"
    out = []
    for path in sorted(root.glob("*/report.json")) if root.is_dir() else []:
        try:
            out.append(read_json(path, what="session report"))
        except DocumentError as exc:
            logger.warning("figures: skipped %s", exc)
            if unreadable is not None:
                unreadable.append(str(exc))
    return out


def _corruptions(report: dict[str, Any]) -> dict[str, Any]:
    meta = (report.get("session") or {}).get("metadata") or {}
    extra = meta.get("extra")
    c = extra.get("corruptions") if isinstance(extra, dict) else None
    return c if isinstance(c, dict) else {}


def us_noise(report: dict[str, Any]) -> float:
    """How much the ultrasound was up against: (1 − visibility) + (1 − coupling) + device noise."""
    c = _corruptions(report)
    return (
        (1.0 - float(c.get("visibility", 1.0)))
        + (1.0 - float(c.get("coupling", 1.0)))
        + float(c.get("device_noise", 0.0))
    )


def force_noise(report: dict[str, Any]) -> float:
    """How much the force was up against: subject-motion events + 2 × the muscularity boost."""
    c = _corruptions(report)
    motion = c.get("motion")
    events = motion.get("events", 0) if isinstance(motion, dict) else 0
    return float(events) + 2.0 * float(c.get("muscularity_boost", 0.0))


def conditions(report: dict[str, Any]) -> str:
    return describe_conditions((report.get("session") or {}).get("metadata") or {})


def choose_cases(reports: list[dict[str, Any]]) -> dict[str, tuple[dict[str, Any], str]]:
    """A good, a noisy-US and a noisy-force session (labelled ones first), each with why it was chosen."""
    pool = [r for r in reports if r.get("labels")] or list(reports)
    if not pool:
        return {}
    chosen: dict[str, tuple[dict[str, Any], str]] = {}
    used: set[str] = set()

    def pick(case: str, key: Any, why: str) -> None:
        free = [r for r in pool if r.get("session_id") not in used] or pool
        best = max(free, key=key)
        used.add(str(best.get("session_id")))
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


def _lumbar(report: dict[str, Any]) -> list[dict[str, Any]]:
    labels = report.get("labels") or {}
    return [
        {"level": lv["level"], "start_mm": float(lv["start_mm"]), "end_mm": float(lv["end_mm"])}
        for lv in labels.get("levels", [])
        if lv.get("level") in LEVEL_COLOURS and lv.get("start_mm") is not None
    ]


def _values(signal: dict[str, Any] | None) -> list[float] | None:
    if not signal or signal.get("values") is None:
        return None
    return [float("nan") if v is None else float(v) for v in signal["values"]]


def _chosen_caption(cases: dict[str, tuple[dict[str, Any], str]]) -> str:
    return "; ".join(f"{case}: {r.get('session_id')}, chosen for {why}" for case, (r, why) in cases.items())


def figure_signals(cases: dict[str, tuple[dict[str, Any], str]]) -> FigureResult:
    """Force and US signals along the scan with the labelled level extents, one panel per case."""
    simulated = all(bool(r.get("simulated")) for r, _ in cases.values())
    fig = new_figure(7.0, 1.9 * len(cases) + 0.4)
    axes = np.atleast_1d(fig.subplots(len(cases), 1, sharex=False))
    data: dict[str, Any] = {"cases": {}}
    for ax, (case, (report, why)) in zip(axes, cases.items(), strict=True):
        sig = report.get("signals") or {}
        x = [float(v) for v in sig.get("positions_mm") or []]
        force, us = _values(sig.get("force")), _values(sig.get("us"))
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
        ax.set_title(f"{case}: {report.get('session_id')}", loc="left")
        ax.legend(loc="upper right", ncol=2)
        data["cases"][case] = {
            "session_id": report.get("session_id"),
            "why": why,
            "positions_mm": x,
            "force": force,
            "us": us,
            "labelled": labelled,
        }
    axes[-1].set_xlabel("position along the scan [mm] (shaded: labelled levels)")
    mark_simulated(fig, simulated)
    caption = (
        f"{sim_prefix(simulated)}Force and ultrasound signals (normalised, on the spatial grid) with the "
        f"labelled lumbar levels for three sessions of the cohort run — {_chosen_caption(cases)}."
    )
    return FigureResult("signals_cases", caption, fig, data, simulated=simulated)


def figure_predictions(cases: dict[str, tuple[dict[str, Any], str]]) -> FigureResult:
    """Per case, one row per method with its predicted level extents above the labelled ones."""
    simulated = all(bool(r.get("simulated")) for r, _ in cases.values())
    fig = new_figure(7.0, 1.6 * len(cases) + 0.5)
    axes = np.atleast_1d(fig.subplots(len(cases), 1, sharex=False))
    data: dict[str, Any] = {"cases": {}}
    for ax, (case, (report, why)) in zip(axes, cases.items(), strict=True):
        methods = report.get("methods") or {}
        labelled = _lumbar(report)
        rows: dict[str, Any] = {}
        names = [v for v in METHOD_ORDER if v in methods] + [v for v in methods if v not in METHOD_ORDER]
        for k, variant in enumerate(names):
            m = methods[variant]
            y = len(names) - k
            segs = [
                {"level": lv["level"], "start_mm": float(lv["start_mm"]), "end_mm": float(lv["end_mm"])}
                for lv in m.get("levels") or []
            ]
            for seg in segs:
                ax.broken_barh(
                    [(seg["start_mm"], seg["end_mm"] - seg["start_mm"])],
                    (y - 0.35, 0.7),
                    color=LEVEL_COLOURS.get(seg["level"], "0.5"),
                )
            scores = m.get("scores") or {}
            rows[variant] = {
                "name": m.get("name", variant),
                "ran": bool(m.get("ran")),
                "segments": segs,
                "n_correct": scores.get("n_correct"),
                "n_levels": scores.get("n_levels"),
            }
            label = m.get("name", variant)
            if scores:
                label += f" {scores.get('n_correct')}/{scores.get('n_levels')}"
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
        ax.set_title(f"{case}: {report.get('session_id')}", loc="left")
        data["cases"][case] = {
            "session_id": report.get("session_id"),
            "why": why,
            "methods": rows,
            "labelled": labelled,
        }
    axes[-1].set_xlabel("position along the scan [mm]")
    mark_simulated(fig, simulated)
    caption = (
        f"{sim_prefix(simulated)}Predicted level extents of each method (force only, US only, fusion; "
        "correct/labelled levels beside the name) above the labelled extents, for the sessions of the "
        f"signals figure — {_chosen_caption(cases)}."
    )
    return FigureResult("predictions_cases", caption, fig, data, simulated=simulated)

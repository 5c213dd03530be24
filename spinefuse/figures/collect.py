"""Every table and figure of a results folder laid out as `reproduce` writes it:

    cnn/study.json           Tables II, III
    fusion/fusion.json       Table IV
    cohort/sessions/*/       signals and predictions of a good / noisy-US / noisy-force case
    facet/facets.json        facet table and facet error figure (optional)

plus the force figures, simulated on the spot. A missing input skips its figures (the index says what was
missing); it never stops the others."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..log import logger
from .force import ForceFigureConfig, figure_force_over_vertebra, figure_force_vs_setpoint
from .result import FigureResult, skipped
from .sessions import choose_cases, figure_predictions, figure_signals, load_reports
from .tables import figure_facet_errors, table_facets, table_ii, table_iii, table_iv_result
from .write import write_figures

STUDY = Path("cnn") / "study.json"
FUSION = Path("fusion") / "fusion.json"
COHORT = Path("cohort")
FACETS = Path("facet") / "facets.json"


def _json(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def figures_from_results(
    results_dir: str | Path, *, force: ForceFigureConfig | None = None, force_figures: bool = True
) -> list[FigureResult]:
    """Every table and figure the folder's results allow, and a skipped placeholder for each that they do
    not."""
    root = Path(results_dir)
    out: list[FigureResult] = []
    study = _json(root / STUDY)
    if study is not None and study.get("table_ii"):
        out.append(table_ii(study))
        out.append(
            table_iii(study) if study.get("test") else skipped("table_iii", "Table III", f"test in {STUDY}")
        )
    else:
        out += [skipped(n, n, str(root / STUDY)) for n in ("table_ii", "table_iii")]
    fusion = _json(root / FUSION)
    if fusion is not None and fusion.get("sessions"):
        out.append(table_iv_result(fusion))
    else:
        out.append(skipped("table_iv", "Table IV", str(root / FUSION)))
    cases = choose_cases(load_reports(root / COHORT))
    if cases:
        out += [figure_signals(cases), figure_predictions(cases)]
    else:
        where = str(root / COHORT / "sessions" / "*" / "report.json")
        out += [skipped(n, n, where) for n in ("signals_cases", "predictions_cases")]
    facets = _json(root / FACETS)
    if facets is not None and facets.get("table"):
        out += [table_facets(facets), figure_facet_errors(facets)]
    else:
        out += [skipped(n, n, str(root / FACETS)) for n in ("table_facets", "facet_errors")]
    if force_figures:
        out += [figure_force_vs_setpoint(force), figure_force_over_vertebra(force)]
    for r in out:
        if r.skipped:
            logger.info("skipping %s: missing %s", r.name, r.missing)
    return out


def make_figures(
    results_dir: str | Path,
    out_dir: str | Path,
    *,
    force: ForceFigureConfig | None = None,
    force_figures: bool = True,
) -> tuple[Path, list[FigureResult]]:
    """`figures_from_results` written by `write_figures`; returns index.md's path and the results."""
    results = figures_from_results(results_dir, force=force, force_figures=force_figures)
    try:
        index = write_figures(results, out_dir, title="spinefuse: the paper's tables and figures")
    finally:
        _close(results)
    return index, results


def _close(results: list[FigureResult]) -> None:
    for r in results:
        if r.figure is not None:
            r.figure.clear()

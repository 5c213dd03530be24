"""Every table and figure of a results folder laid out as `reproduce` writes it:

    cnn/study.json           Tables II, III
    fusion/fusion.json       Table IV
    cohort/sessions/*/       signals and predictions of a good / noisy-US / noisy-force case
    facet/facets.json        facet table and facet error figure (optional)

plus the force figures, simulated on the spot. A missing or unusable input skips its figures (the index
says which input and why: missing, corrupt, or without the section needed); it never stops the others."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import DocumentError
from ..fsutil import read_json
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


def _json(path: Path, what: str) -> tuple[dict[str, Any] | None, str | None]:
    """The document at `path`, or None and what was wrong with it (None when the file is simply absent)."""
    try:
        return read_json(path, what=what), None
    except DocumentError as exc:
        if exc.reason == "missing":
            return None, None
        logger.warning("figures: %s", exc)
        return None, f"{exc} (corrupt, not missing)"


def _lacking(path: Path, doc: dict[str, Any] | None, why: str | None, key: str) -> str | None:
    """Why a present document cannot feed its figures: corrupt (`why`) or without `key`."""
    if why is not None or doc is None:
        return why
    return f"{path} holds no {key!r} section"


def figures_from_results(
    results_dir: str | Path, *, force: ForceFigureConfig | None = None, force_figures: bool = True
) -> list[FigureResult]:
    """Every table and figure the folder's results allow, and a skipped placeholder for each that they do
    not, saying why: the input is missing, corrupt, or lacks what the figure needs."""
    root = Path(results_dir)
    out: list[FigureResult] = []
    study, why = _json(root / STUDY, "CNN study (study.json)")
    if study is not None and study.get("table_ii"):
        out.append(table_ii(study))
        out.append(
            table_iii(study) if study.get("test") else skipped("table_iii", "Table III", f"test in {STUDY}")
        )
    else:
        why = _lacking(root / STUDY, study, why, "table_ii")
        out += [skipped(n, n, str(root / STUDY), why) for n in ("table_ii", "table_iii")]
    fusion, why = _json(root / FUSION, "fusion study (fusion.json)")
    if fusion is not None and fusion.get("sessions"):
        out.append(table_iv_result(fusion))
    else:
        why = _lacking(root / FUSION, fusion, why, "sessions")
        out.append(skipped("table_iv", "Table IV", str(root / FUSION), why))
    unreadable: list[str] = []
    cases = choose_cases(load_reports(root / COHORT, unreadable))
    if cases:
        out += [figure_signals(cases), figure_predictions(cases)]
    else:
        where = str(root / COHORT / "sessions" / "*" / "report.json")
        why = None
        if unreadable:
            why = f"no readable {where}: {len(unreadable)} corrupt ({'; '.join(unreadable[:3])})"
        out += [skipped(n, n, where, why) for n in ("signals_cases", "predictions_cases")]
    facets, why = _json(root / FACETS, "facet results (facets.json)")
    if facets is not None and facets.get("table"):
        out += [table_facets(facets), figure_facet_errors(facets)]
    else:
        why = _lacking(root / FACETS, facets, why, "table")
        out += [skipped(n, n, str(root / FACETS), why) for n in ("table_facets", "facet_errors")]
    if force_figures:
        out += [figure_force_vs_setpoint(force), figure_force_over_vertebra(force)]
    for r in out:
        if r.skipped:
            logger.info("skipping %s: %s", r.name, r.reason)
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

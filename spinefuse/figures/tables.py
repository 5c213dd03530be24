"""The paper's tables from a results folder's JSON: Table II / III (`cnn/study.json`), Table IV
(`fusion/fusion.json`) and the facet table (`facet/facets.json`), each as Markdown and CSV, ours beside the
paper's."""

from __future__ import annotations

import csv
import io
from typing import Any

import numpy as np

from ..evaluate.levels import scores_from_dict, table_iv
from ..facet.evaluate import PAPER_FACETS, FacetTable
from ..levels.scheme import METHOD_NAMES
from ..paper import FACETS, TABLE_II, TABLE_III
from ..studies.cnn import MODE_TITLES, confusion_table
from ..table import Table, markdown_table
from .result import FigureResult, sim_prefix


def _csv(rows: list[list[Any]]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


def _ms(mean: float | None, std: float | None) -> str:
    return "–" if mean is None else f"{mean:.3f} ± {std or 0.0:.3f}"


def table_ii(study: dict[str, Any]) -> FigureResult:
    """Table II: k-fold CV accuracy per architecture × training mode (mean ± std), ours and the paper's."""
    simulated = bool(study.get("simulated"))
    rows: list[dict[str, Any]] = []
    csv_rows: list[list[Any]] = [
        ["architecture", "mode", "mean", "std", "n_folds", "paper_mean", "paper_std"]
    ]
    for row in study.get("table_ii", []):
        arch = row["architecture"]
        for mode in ("random", "finetune", "last-layer"):
            cell = row.get(mode)
            if not isinstance(cell, dict):
                continue
            paper = TABLE_II[arch].get(mode) if arch in TABLE_II else None
            rows.append(
                {
                    "architecture": arch,
                    "mode": mode,
                    "mean": float(cell["mean"]),
                    "std": float(cell["std"]),
                    "folds": list(cell.get("folds", [])),
                    "paper": paper,
                }
            )
            csv_rows.append(
                [
                    arch,
                    mode,
                    f"{cell['mean']:.4f}",
                    f"{cell['std']:.4f}",
                    len(cell.get("folds", [])),
                    *(paper if paper else ("", "")),
                ]
            )
    table = Table(
        ("architecture", "training mode", "accuracy (ours)", "accuracy (paper)"),
        tuple(
            (
                r["architecture"],
                MODE_TITLES.get(r["mode"], r["mode"]),
                _ms(r["mean"], r["std"]),
                _ms(*r["paper"]) if r["paper"] else "–",
            )
            for r in rows
        ),
    )
    folds = study.get("folds", "k")
    caption = (
        f"{sim_prefix(simulated)}Table II: {folds}-fold cross-validation frame accuracy over subjects of the "
        "frame CNNs per architecture and training mode, ours beside the paper's."
    )
    body = f"{markdown_table(table)}\n"
    return FigureResult(
        "table_ii",
        caption,
        data={"rows": rows, "folds": folds},
        tables={"md": f"{caption}\n\n{body}", "csv": _csv(csv_rows)},
        simulated=simulated,
        body_md=body,
    )


def table_iii(study: dict[str, Any]) -> FigureResult:
    """Table III: the confusion matrix of the best CNN on the test subjects, beside `paper.TABLE_III`."""
    simulated = bool(study.get("simulated"))
    test, best = study["test"], study.get("best") or ["?", "?"]
    (gg, gv), (vg, vv) = test["confusion"]
    caption = (
        f"{sim_prefix(simulated)}Table III: confusion matrix of the best frame CNN ({best[0]}, "
        f"{MODE_TITLES.get(best[1], best[1])}) on the test subjects: accuracy {test['accuracy']:.3f} over "
        f"n = {test['n']} frames (paper: ResNet18 fine-tuned, {TABLE_III.accuracy:.3f} over "
        f"n = {TABLE_III.n_frames:,})."
    )
    accuracy = Table.of(
        ("", "ours", "paper"),
        (
            ("accuracy", f"{test['accuracy']:.3f}", f"{TABLE_III.accuracy:.3f}"),
            ("frames", test["n"], str(TABLE_III.n_frames)),
        ),
    )
    confusion = confusion_table(test["confusion"])
    body = f"{markdown_table(confusion)}\n\n{markdown_table(accuracy)}\n"
    csv_text = _csv(
        [
            ["true", "predicted_gap", "predicted_vertebra"],
            ["gap", gg, gv],
            ["vertebra", vg, vv],
            ["accuracy", test["accuracy"], ""],
            ["paper_accuracy", TABLE_III.accuracy, ""],
        ]
    )
    data = {
        "confusion": test["confusion"],
        "accuracy": test["accuracy"],
        "n": test["n"],
        "best": best,
        "paper_accuracy": TABLE_III.accuracy,
    }
    return FigureResult(
        "table_iii",
        caption,
        data=data,
        tables={"md": f"{caption}\n\n{body}", "csv": csv_text},
        simulated=simulated,
        body_md=body,
    )


def table_iv_result(fusion: dict[str, Any], seed: str | None = None) -> FigureResult:
    """Table IV from fusion.json: per method, correctly classified levels and distance [mm] on the test
    sessions of one seed (default: the first), ours beside the paper's; all seeds' counts in `data`."""
    simulated = bool(fusion.get("simulated"))
    sessions: dict[str, dict[str, list[dict[str, Any]]]] = fusion.get("sessions", {})
    seeds = sorted({s for by_seed in sessions.values() for s in by_seed}, key=lambda s: int(s))
    seed = seed if seed is not None else (seeds[0] if seeds else None)
    rows = {
        METHOD_NAMES.get(v, v): [scores_from_dict(d) for d in by_seed.get(str(seed), [])]
        for v, by_seed in sessions.items()
    }
    table = table_iv(rows)
    n_sessions = max((r.n_sessions for r in table.rows), default=0)
    caption = (
        f"{sim_prefix(simulated)}Table IV: vertebral levels correctly classified (overlap > 0.5) and "
        f"distance between predicted and labelled level centres [mm] on {n_sessions} test session(s) at "
        f"the optimal parameters (seed {seed}; seeds run: {', '.join(seeds)}), ours beside the paper's "
        "(5 unseen subjects, 20 levels)."
    )
    per_seed = "\n".join(
        f"- {METHOD_NAMES.get(v, v)}: " + ", ".join(f"{c}" for c in counts)
        for v, counts in (fusion.get("correct_by_seed") or {}).items()
    )
    body = (
        f"{table.to_markdown()}\nCorrectly classified levels per seed ({', '.join(seeds)}):\n\n{per_seed}\n"
    )
    data = {
        "seed": seed,
        "seeds": seeds,
        "rows": [r._asdict() for r in table.rows],
        "correct_by_seed": fusion.get("correct_by_seed"),
    }
    return FigureResult(
        "table_iv",
        caption,
        data=data,
        tables={"md": f"{caption}\n\n{body}", "csv": table.to_csv()},
        simulated=simulated,
        body_md=body,
    )


def table_facets(facets: dict[str, Any]) -> FigureResult:
    """The facet table: planes within / beyond 5 mm with their error mean ± std, ours beside the paper's."""
    simulated = bool(facets.get("simulated"))
    t = facets["table"]
    ours = FacetTable(
        int(t["n"]),
        int(t["within"]),
        t.get("within_mean_mm"),
        t.get("within_std_mm"),
        int(t["beyond"]),
        t.get("beyond_mean_mm"),
        t.get("beyond_std_mm"),
        float(t.get("threshold_mm", 5.0)),
        int(t.get("ddof", 0)),
    )
    caption = (
        f"{sim_prefix(simulated)}Facet planes detected within / beyond {ours.threshold_mm:g} mm of the "
        f"labelled plane on the test sweeps ({ours.n} planes), with the error mean ± std [mm], ours beside "
        f"the paper's ({FACETS.n} planes: {FACETS.within} within at {FACETS.within_mean_mm:.2f} ± "
        f"{FACETS.within_std_mm:.2f} mm)."
    )
    body = ours.markdown()
    csv_rows: list[list[Any]] = [
        [
            "group",
            "planes",
            "n",
            "mean_mm",
            "std_mm",
            "paper_planes",
            "paper_n",
            "paper_mean_mm",
            "paper_std_mm",
        ]
    ]
    for group, within in (("within", True), ("beyond", False)):
        mine, theirs = ours._group(within), PAPER_FACETS._group(within)
        csv_rows.append(
            [
                group,
                mine[0],
                ours.n,
                mine[1] if mine[1] is not None else "",
                mine[2] if mine[2] is not None else "",
                theirs[0],
                PAPER_FACETS.n,
                theirs[1],
                theirs[2],
            ]
        )
    return FigureResult(
        "table_facets",
        caption,
        data={"ours": ours.to_dict(), "paper": PAPER_FACETS.to_dict()},
        tables={"md": f"{caption}\n\n{body}", "csv": _csv(csv_rows)},
        simulated=simulated,
        body_md=body,
    )


def figure_facet_errors(facets: dict[str, Any]) -> FigureResult:
    """Error [mm] of every detected test facet plane (by level and side), 5 mm and the chance mean."""
    from .style import LEVEL_COLOURS, mark_simulated, new_figure

    simulated = bool(facets.get("simulated"))
    dets = facets.get("detections") or []
    threshold = float((facets.get("table") or {}).get("threshold_mm", 5.0))
    fig = new_figure(6.0, 3.4)
    ax = fig.subplots()
    errors = np.array([float(d["error_mm"]) for d in dets], dtype=np.float64)
    xs = np.arange(len(dets))
    colours = [LEVEL_COLOURS.get(str(d.get("level")), "0.4") for d in dets]
    ax.bar(xs, errors, color=colours)
    ax.axhline(threshold, color="#b00020", ls="--", lw=0.8, label=f"{threshold:g} mm (clinically effective)")
    chance = (facets.get("chance") or {}).get("mean_error_mm")
    if isinstance(chance, int | float) and np.isfinite(chance):
        ax.axhline(float(chance), color="0.4", ls=":", lw=0.8, label=f"chance detector mean {chance:.1f} mm")
    ax.set_xticks(
        xs,
        [f"{d.get('level') or '?'} {str(d.get('side', ''))[:1].upper()}" for d in dets],
        rotation=90,
        fontsize=6,
    )
    ax.set_ylabel("error to labelled plane [mm]")
    ax.set_xlabel("test facet plane (level, side)")
    ax.legend()
    mark_simulated(fig, simulated)
    within = int(np.sum(errors < threshold))
    caption = (
        f"{sim_prefix(simulated)}Facet-plane error of every test plane: {within}/{len(dets)} within "
        f"{threshold:g} mm (paper: {FACETS.within_text}, the other {FACETS.beyond_text}); bars coloured by "
        "level."
    )
    data = {
        "errors_mm": errors,
        "levels": [d.get("level") for d in dets],
        "sides": [d.get("side") for d in dets],
        "threshold_mm": threshold,
        "within": within,
    }
    return FigureResult("facet_errors", caption, fig, data, simulated=simulated)

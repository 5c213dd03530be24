"""The choice among the adaptation's candidates on the validation recordings (`train.adapt`, step 5): each
candidate's agreement with the force pseudo-labels through `analyze`, and the rule that picks one."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from ...analyze import analyze_session, locate_levels
from ...fusion.bundle import ModelBundle
from ...io import open_session
from ...progress import StageProgress
from ..heldout import PIPELINE_OPTIONS
from .pseudo_labels import PseudoLabelled, levels_agreeing

CANDIDATES = ("source", "frame CNN", "frame CNN + US localiser")
"""The bundles validation chooses among, simplest first."""
CHOICE_RULE = (
    "on the validation recordings, through analyze with its defaults: a candidate whose fusion agrees with "
    "the force pseudo-labels on fewer levels than the source bundle's is not eligible; among the others the "
    "best by (1) US-only levels agreeing with the force pseudo-labels (IoU > 0.5; abstained = not "
    "agreeing), (2) recordings whose US signal passes the signal check, (3) frame agreement with the "
    "pseudo-labels, higher by more than its standard error on the validation frames; a candidate that "
    "changes more replaces a simpler one only when strictly better"
)


@dataclass
class Candidate:
    """One bundle validation compares, and its figures on the validation recordings."""

    name: str
    bundle: ModelBundle
    figures: dict[str, Any] = field(default_factory=dict)


def choose(figures: dict[str, dict[str, Any]]) -> tuple[str, str]:
    """The candidate `CHOICE_RULE` prefers among `figures` (name → validation figures, `CANDIDATES`
    order, `source` first) and why, in one sentence."""
    names = [n for n in CANDIDATES if n in figures]
    src = figures["source"]

    def better(a: str, b: str) -> bool:
        fa, fb = figures[a], figures[b]
        ka = (int(fa["us_levels_agreeing"]), int(fa["us_signal_check_passed"]))
        kb = (int(fb["us_levels_agreeing"]), int(fb["us_signal_check_passed"]))
        if ka != kb:
            return ka > kb
        p, n = float(fb["frame_agreement"]), int(fb.get("frames") or 0)
        se = math.sqrt(max(p * (1.0 - p), 0.0) / n) if n else 0.0
        return float(fa["frame_agreement"]) - p > se

    best = "source"
    notes: list[str] = []
    for name in names[1:]:
        if figures[name]["fusion_levels_agreeing"] < src["fusion_levels_agreeing"]:
            notes.append(
                f"{name} not eligible: its fusion agrees on "
                f"{figures[name]['fusion_levels_agreeing']} levels, the source's on "
                f"{src['fusion_levels_agreeing']}"
            )
            continue
        if better(name, best):
            best = name
    total = src["pseudo_levels"]
    shown = "; ".join(
        f"{n}: US-only {figures[n]['us_levels_agreeing']}/{total} levels agreeing, US check "
        f"{figures[n]['us_signal_check_passed']}/{figures[n]['recordings']}, frames "
        f"{figures[n]['frame_agreement']:.3f}, fusion {figures[n]['fusion_levels_agreeing']}/{total}"
        for n in names
    )
    why = f"{best} chosen on validation ({shown})"
    return best, why + (f"; {'; '.join(notes)}" if notes else "")


def validation_figures(
    candidates: Sequence[Candidate],
    val: Sequence[PseudoLabelled],
    frame_agreement: dict[str, float],
    frames: int,
    report: StageProgress,
) -> dict[str, dict[str, Any]]:
    """Each candidate's figures on the validation recordings (`train.adapt`, step 5). The source's come
    from the pseudo-labelling analyses; the candidates sharing a frame CNN share its signals."""
    total = sum(len(r.levels) for r in val)
    out: dict[str, dict[str, Any]] = {
        "source": {
            "us_levels_agreeing": sum(r.us_agreeing for r in val),
            "fusion_levels_agreeing": sum(r.fusion_agreeing for r in val),
            "us_signal_check_passed": sum(r.us_check_passed for r in val),
            "pseudo_levels": total,
            "recordings": len(val),
            "frame_agreement": frame_agreement["source"],
            "frames": frames,
        }
    }
    rest = [c for c in candidates if c.name != "source"]
    if not rest:
        return out
    sums = {c.name: {"us": 0, "fusion": 0, "check": 0} for c in rest}
    for done, rec in enumerate(val, start=1):
        first = rest[0]
        analysis = analyze_session(rec.path, first.bundle, PIPELINE_OPTIONS)
        labels, positions = rec.labels(), analysis.positions_mm
        passed = bool(analysis.signal_quality.get("us") and analysis.signal_quality["us"].informative)
        session = open_session(rec.path)
        for cand in rest:
            methods = analysis.methods
            if cand is not first:
                methods = locate_levels(
                    session,
                    analysis.signals,
                    cand.bundle,
                    rec.session_id,
                    reliance=False,
                    config=PIPELINE_OPTIONS.levels,
                    quality=analysis.signal_quality,
                    agreement=analysis.signal_agreement,
                )
            sums[cand.name]["us"] += levels_agreeing(methods, "us", labels, positions)
            sums[cand.name]["fusion"] += levels_agreeing(methods, "fusion", labels, positions)
            sums[cand.name]["check"] += passed
        report("validating the candidates", done, len(val))
    for cand in rest:
        s = sums[cand.name]
        out[cand.name] = {
            "us_levels_agreeing": s["us"],
            "fusion_levels_agreeing": s["fusion"],
            "us_signal_check_passed": s["check"],
            "pseudo_levels": total,
            "recordings": len(val),
            "frame_agreement": frame_agreement["frame CNN"],
            "frames": frames,
        }
    return out

"""Fusion against each single modality in the unseen-families study: per family, paired over its subjects
(one session each) and Holm-adjusted over every comparison of the study (`evaluate.compare`)."""

from __future__ import annotations

from dataclasses import replace

from ...evaluate.compare import CompareConfig, PairedComparison, adjust_claims, fusion_claim
from ...levels.scheme import METHOD_NAMES, METHODS
from ...table import Table, markdown_table
from .study import UnseenStudy


def study_claims(
    study: UnseenStudy, config: CompareConfig | None = None
) -> dict[str, tuple[list[PairedComparison], str]]:
    """Per family, fusion against force and against US over its sessions (one per subject: the subject is
    the unit), Holm-adjusted over every comparison of the study (`evaluate.compare`)."""
    config = config or CompareConfig()
    raw: dict[str, list[PairedComparison]] = {}
    for name, sessions in study.families.items():
        if not all(m in s.methods for s in sessions for m in METHODS):
            continue
        rows = {
            METHOD_NAMES[m]: [replace(s.methods[m].scores, session=s.session_id) for s in sessions]
            for m in METHODS
        }
        subjects = {s.session_id: s.session_id for s in sessions}
        raw[name] = fusion_claim(rows, subjects=subjects, config=config, adjust=False)[0]
    planned = 2 * len(study.planned) if study.planned else None  # a partial study is adjusted for all
    return adjust_claims(raw, family_size=max(planned or 0, 2 * len(raw)) or None)


def claim_markdown(study: UnseenStudy) -> list[str]:
    """The claim check of every family: a table of verdicts and the sentences behind them."""
    claims = study_claims(study)
    if not claims:
        return ["No family has all three methods.\n"]
    n = sum(len(pairs) for pairs, _ in claims.values())
    rows = []
    sentences = []
    for name, (pairs, conclusion) in claims.items():
        cells = [
            f"{p.verdict} ({p.difference:+d} levels, {p.n_subjects} subjects, Holm p = {p.p_verdict:.2g})"
            for p in pairs
        ]
        rows.append((name, *cells, conclusion))
        sentences += [f"- {name}: {p.sentence()}" for p in pairs]
    table = Table.of(("Family", "Fusion vs Force", "Fusion vs US", "Conclusion"), rows)
    return [
        "Each family's sessions are one per subject; the comparison is over subjects (exact sign-flip "
        "permutation test of the per-subject differences in levels correct, bootstrap over subjects, "
        f"'insufficient data' below {CompareConfig().min_subjects} subjects), Holm-adjusted over the {n} "
        "comparisons of this study (`spinefuse.evaluate.compare`).\n",
        markdown_table(table) + "\n",
        *sentences,
        "",
    ]


__all__ = ["claim_markdown", "study_claims"]

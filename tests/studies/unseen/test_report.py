"""The study's Markdown report: fields the analysis results do not carry are 'n/a', the data are marked
SIMULATED and a partial study says which families are not evaluated yet."""

from __future__ import annotations

from spinefuse.studies.unseen.outcomes import SessionOutcome
from spinefuse.studies.unseen.report import NA, study_markdown
from spinefuse.studies.unseen.study import BundleInfo, UnseenStudy


def _force_row(markdown: str) -> list[str]:
    """The cells of the abstention table's row of the family 'invivo', method Force."""
    return next(line for line in markdown.splitlines() if line.startswith("| invivo | Force | 6 |")).split(
        " | "
    )


def test_fields_not_carried_are_na_not_zero(
    unflagged: list[SessionOutcome], flagged: list[SessionOutcome], info: BundleInfo
) -> None:
    md = study_markdown(UnseenStudy({"invivo": unflagged}, info, {"subjects": 2}))
    assert _force_row(md)[8:10] == [NA, NA]
    assert "SIMULATED" in md
    flagged_md = study_markdown(UnseenStudy({"invivo": flagged}, info, {"subjects": 2}))
    assert _force_row(flagged_md)[3:10] == ["3", "1", "1", "1", "0", "0/2", "1"]
    partial = UnseenStudy({"invivo": unflagged}, info, {}, planned=("invivo", "phantom"))
    assert "PARTIAL: not evaluated (yet): phantom." in study_markdown(partial)
    assert "PARTIAL" not in md

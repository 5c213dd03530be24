"""The SIMULATED notice, in one place: every result made from simulated data says so with these texts.

`SIMULATED` is the mark; `simulated_notice` the one-line statement of what the data was (a "Data: …" line);
`simulated_title` and `simulated_caption` the mark on a title and on a figure or table caption; the longer
banners of the documents that carry one (a session report, the unseen-family study, `reproduce`'s summary)
are the constants below.
"""

from __future__ import annotations

SIMULATED = "SIMULATED"
"""The mark every figure, table, report and summary made from simulated data carries."""
SIMULATOR = "spinefuse.sim"
"""Where simulated sessions come from."""

SESSION_BANNER = (
    f"{SIMULATED}: this session comes from spinefuse's simulator, not from a person. The results show what "
    "the software does on synthetic data; they say nothing about clinical accuracy."
)
"""The banner of a session report (`report`) of a simulated session."""
UNSEEN_STUDY_NOTICE = (
    f"**{SIMULATED}.** Every session below was written by spinefuse's simulator (`{SIMULATOR}`); none is a "
    "recording of a person. These figures say how the bundle copes with conditions its training did not "
    "contain, on simulated data; they are not clinical accuracy."
)
"""The notice of the unseen-family study (`studies.unseen`)."""
REPRODUCE_NOTICE = (
    f"**{SIMULATED}**: every number below comes from sessions simulated by {SIMULATOR}, not from "
    "recordings of people; they check that the pipeline runs end to end and behaves like the paper's, "
    "they are not a replication of its clinical results."
)
"""The notice of `reproduce`'s summary.md."""


def simulated_notice(n_simulated: int | None = None, n_total: int | None = None) -> str:
    """What the data was, without a full stop: all sessions simulated (`n_simulated` None, or at least
    `n_total`), one simulated session (`n_simulated` 1 and no other), or `n_simulated` of `n_total`."""
    if n_simulated is not None and n_total is not None and n_simulated < n_total:
        return f"{n_simulated} of {n_total} sessions are {SIMULATED} ({SIMULATOR})"
    if n_simulated == 1 and n_total in (None, 1):
        return f"{SIMULATED} session ({SIMULATOR}), not a recording of a person"
    return f"{SIMULATED} sessions ({SIMULATOR}), not recordings of people"


def data_description(simulated: bool) -> str:
    """'SIMULATED sessions (spinefuse.sim), not recordings of people' or 'recorded sessions'."""
    return simulated_notice() if simulated else "recorded sessions"


def simulated_title(title: str, simulated: bool) -> str:
    """`title`, marked ' (SIMULATED)' when the data is simulated."""
    return f"{title} ({SIMULATED})" if simulated else title


def simulated_caption(simulated: bool) -> str:
    """The start of a figure's or table's caption: 'SIMULATED data. ' when simulated, else ''."""
    return f"{SIMULATED} data. " if simulated else ""

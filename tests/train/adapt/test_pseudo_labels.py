"""Force pseudo-labels: the split of the pseudo-labelled recordings by subject, by recording when they come
from one subject."""

from __future__ import annotations

from spinefuse.train.adapt.config import AdaptConfig
from spinefuse.train.adapt.pseudo_labels import PseudoLabelled, split_recordings


def _rec(session: str, subject: str, levels: int = 5, **figures: object) -> PseudoLabelled:
    spans = tuple(
        (name, 30.0 * k, 30.0 * k + 20.0, 0.9) for k, name in enumerate(("L5", "L4", "L3", "L2", "L1"))
    )
    return PseudoLabelled(f"/x/{session}.mcap", session, subject, True, spans[:levels], **figures)  # type: ignore[arg-type]


def test_split_is_by_subject_or_by_recording_of_one_subject() -> None:
    recs = [_rec(f"s{i}-{j}", f"S{i}") for i in range(3) for j in range(2)]
    adapt, val, by = split_recordings(recs, AdaptConfig(seed=3))
    assert by == "subject" and len(val) == 2 and len(adapt) == 4  # round(0.34 × 3) = 1 of 3 subjects
    assert not {r.subject_id for r in adapt} & {r.subject_id for r in val}
    one = [_rec(f"r{j}", "S0") for j in range(2)]
    adapt, val, by = split_recordings(one, AdaptConfig())
    assert by == "recording" and len(adapt) == len(val) == 1

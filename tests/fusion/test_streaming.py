"""Streaming localiser: the commit rule names a level only once the probe has passed it, in order, never
renames; on a simulated session replayed with the shipped bundle the commits are behind the probe and agree
with offline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.fusion.streaming import CommitRule, Run, StreamingConfig


def _rule(**kw: float) -> CommitRule:
    return CommitRule(StreamingConfig(**kw))  # type: ignore[arg-type]


def test_the_issue_example_commits_nothing_ahead_of_the_probe_and_never_renames() -> None:
    rule = _rule(margin_mm=5.0, min_confidence=0.6)
    # nothing committed yet: the earliest decoded run may be any level, but it must pass the threshold
    rule.update(6.0, 115.0, [Run("L5", 34.0, 45.0, 0.55), Run("L4", 70.0, 80.0, 0.9)])
    assert rule.committed == []  # the earliest run (L5) is below the confidence threshold: wait
    new = rule.update(6.25, 120.0, [Run("L5", 30.0, 48.0, 0.8), Run("L4", 70.0, 82.0, 0.9)])
    assert [c.level for c in new] == ["L5"] and rule.pending == "L4"
    # at most one commit per update; the next must be L4 and start after L5's end
    new = rule.update(6.5, 125.0, [Run("L5", 30.0, 48.0, 0.8), Run("L3", 70.0, 82.0, 0.9)])
    assert new == [] and rule.pending == "L4"  # the run after L5 is called L3: not the next level, wait
    new = rule.update(6.75, 86.0, [Run("L5", 31.0, 49.0, 0.8), Run("L4", 70.0, 82.0, 0.9)])
    assert new == []  # 82 mm is not 5 mm behind a probe at 86 mm
    new = rule.update(7.0, 87.5, [Run("L5", 31.0, 49.0, 0.8), Run("L4", 70.0, 82.0, 0.9)])
    assert [c.level for c in new] == ["L4"] and new[0].committed_probe_mm == 87.5
    # a later decode that calls the first run L4 does not rename L5; a consistent L5 run refines it
    rule.update(7.25, 95.0, [Run("L4", 30.0, 48.0, 0.9), Run("L3", 70.0, 82.0, 0.9)])
    assert [c.level for c in rule.committed] == ["L5", "L4"]
    assert rule.committed[0].start_mm == 31.0 and rule.committed[0].refinements == 1
    rule.update(7.5, 100.0, [Run("L5", 33.0, 50.0, 0.85)])
    assert rule.committed[0][:3] == ("L5", 33.0, 50.0) and rule.committed[0].refinements == 2
    # a refinement that would overlap the next committed level is refused
    rule.update(7.75, 104.0, [Run("L5", 40.0, 72.0, 0.85)])
    assert rule.committed[0][:3] == ("L5", 33.0, 50.0)


def test_confirmation_and_the_end_of_the_chain() -> None:
    rule = _rule(margin_mm=0.0, min_confidence=0.5, confirm_updates=2)
    assert rule.update(1.0, 60.0, [Run("L5", 30.0, 50.0, 0.9)]) == []
    assert rule.update(1.2, 62.0, [Run("L4", 30.0, 50.0, 0.9)]) == []  # another name: the streak restarts
    assert rule.update(1.4, 64.0, [Run("L4", 31.0, 50.0, 0.9)])[0].level == "L4"  # a partial scan's first
    for k, name in enumerate(("L3", "L2", "L1")):
        start = 70.0 + 30 * k
        rule.update(2.0 + k, start + 25, [Run(name, start, start + 15, 0.9)])
        rule.update(2.1 + k, start + 26, [Run(name, start, start + 15, 0.9)])
    assert [c.level for c in rule.committed] == ["L4", "L3", "L2", "L1"] and rule.pending is None
    assert rule.update(9.0, 300.0, [Run("L1", 250.0, 260.0, 0.9)]) == []


def test_bad_settings() -> None:
    with pytest.raises(ConfigError):
        StreamingConfig(margin_mm=-1.0)
    with pytest.raises(ConfigError):
        StreamingConfig(confirm_updates=0)
    with pytest.raises(ConfigError):
        StreamingConfig(min_confidence=1.5)


@pytest.fixture(scope="module")
def sim_scan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A paper-like simulated scan at the shipped bundle's frame size (a subject not in its training)."""
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.session import SimulationConfig, simulate_session

    path = tmp_path_factory.mktemp("stream") / "scan.mcap"
    subject = sample_subject(np.random.default_rng(2024), "S-stream", bmi=22.0)
    simulate_session(subject, path, config=SimulationConfig(frame_size=(128, 96)), seed=2024, session_id="s")
    return path


def test_replayed_simulated_session_commits_behind_the_probe_and_agrees_with_offline(sim_scan: Path) -> None:
    from spinefuse.fusion.bundle import load_default_bundle
    from spinefuse.io import open_session
    from spinefuse.replay import ReplayOptions, replay_session

    result = replay_session(sim_scan, load_default_bundle(None), ReplayOptions(rate=0.0, update_every_s=0.25))
    session = open_session(sim_scan)
    assert session.labels is not None
    truth = {s.level: (s.start_mm, s.end_mm) for s in session.labels.levels}
    first_name: dict[int, str] = {}
    for u in result.updates:
        assert u.probe_mm is None or all(c.end_mm <= u.probe_mm for c in u.committed)
        for k, c in enumerate(u.committed):
            assert first_name.setdefault(k, c.level) == c.level  # never renamed
            end = truth[c.level][1]
            assert end is not None and c.committed_probe_mm >= end  # named only once the probe passed it
    final = result.updates[-1].committed
    assert [c.level for c in final] == sorted((c.level for c in final), reverse=True)  # L5 first
    assert len(final) >= 3, final
    fusion = result.offline["fusion"]
    offline = {lv.level: lv for lv in fusion.found}
    for c in final:
        if c.level in offline:
            lv = offline[c.level]
            inter = max(0.0, min(c.end_mm, lv.end_mm) - max(c.start_mm, lv.start_mm))
            assert inter / (max(c.end_mm, lv.end_mm) - min(c.start_mm, lv.start_mm)) > 0.5, (c, lv)
    doc = result.to_dict()
    assert doc["updates"][-1]["committed"][0]["level"] == final[0].level
    assert {"probe_mm", "committed", "pending"} <= doc["updates"][-1].keys()

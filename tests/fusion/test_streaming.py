"""Streaming localiser: the commit rule names a level only once the probe has passed it, in order, never
renames; it streams what `analyze` acts on (fusion as the bundle's design says, the fallback of a failed or
missing input), so its last update decodes `analyze`'s levels; on a simulated session replayed with the
shipped bundle the commits are behind the probe and agree with offline."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse.analyze import locate_levels
from spinefuse.errors import ConfigError
from spinefuse.fusion.bundle import ModelBundle, load_bundle
from spinefuse.fusion.designs import DESIGNS, fuse
from spinefuse.fusion.streaming import (
    CommitRule,
    Run,
    StreamingConfig,
    StreamingLocaliser,
    padded_probabilities,
    probe_position_mm,
    stream_sequence,
)
from spinefuse.io import Session, open_session
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.results import by_trust
from spinefuse.signals.quality import SignalCheckConfig
from spinefuse.signals.session import SessionSignals, check_signals, session_signals, signals_agreement


def _rule(**kw: float | bool) -> CommitRule:
    return CommitRule(StreamingConfig(**kw))  # type: ignore[arg-type]


def test_the_issue_example_commits_nothing_ahead_of_the_probe_and_never_renames() -> None:
    # names as decoded (name_by_order off); counting, the default, is the test after the spacing rule's
    rule = _rule(margin_mm=5.0, min_confidence=0.6, name_by_order=False)
    # nothing committed yet: the earliest decoded run may be any level, but it must pass the threshold
    rule.update(6.0, 115.0, [Run("L5", 34.0, 45.0, 0.55), Run("L4", 70.0, 80.0, 0.9)])
    assert rule.committed == []  # the earliest run (L5) is below the confidence threshold: wait
    new = rule.update(6.25, 86.0, [Run("L5", 30.0, 48.0, 0.8), Run("L4", 70.0, 82.0, 0.9)])
    assert [c.level for c in new] == ["L5"] and rule.pending == "L4"  # 82 mm is not 5 mm behind 86 mm
    new = rule.update(6.5, 125.0, [Run("L5", 30.0, 48.0, 0.8), Run("L3", 70.0, 82.0, 0.9)])
    assert new == [] and rule.pending == "L4"  # the run after L5 is called L3: not the next level, wait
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


def test_every_level_that_passed_commits_in_one_update_in_order() -> None:
    rule = _rule(margin_mm=5.0, min_confidence=0.7)
    runs = [Run("L5", 30.0, 50.0, 0.9), Run("L4", 65.0, 85.0, 0.8), Run("L3", 100.0, 118.0, 0.9)]
    new = rule.update(9.0, 120.0, runs)  # L3 ends 2 mm behind the probe: not yet
    assert [(c.level, c.committed_probe_mm) for c in new] == [("L5", 120.0), ("L4", 120.0)]
    assert rule.pending == "L3" and rule.update(9.25, 123.0, runs)[0].level == "L3"
    # a weak run stops the chain there: nothing after it is named either
    weak = _rule(min_confidence=0.7)
    new = weak.update(9.0, 200.0, [Run("L5", 30.0, 50.0, 0.9), Run("L4", 65.0, 85.0, 0.65), runs[2]])
    assert [c.level for c in new] == ["L5"]


def test_a_run_of_two_levels_decoded_as_one_is_neither_committed_nor_a_refinement() -> None:
    rule = CommitRule(StreamingConfig(margin_mm=3.0, min_confidence=0.7, max_run_ratio=1.3), 20.0)
    assert rule.max_run_mm == pytest.approx(26.0)
    assert rule.update(4.0, 80.0, [Run("L5", 30.0, 70.0, 0.9)]) == []  # 40 mm: L5 and L4 together
    new = rule.update(4.5, 80.0, [Run("L5", 30.0, 52.0, 0.9), Run("L4", 62.0, 70.0, 0.6)])
    assert [(c.level, c.end_mm) for c in new] == [("L5", 52.0)] and rule.pending == "L4"
    rule.update(5.0, 84.0, [Run("L5", 30.0, 60.0, 0.9)])  # a 30 mm L5 does not replace the 22 mm one
    assert rule.committed[0][:3] == ("L5", 30.0, 52.0) and rule.committed[0].refinements == 0
    rule.update(5.5, 90.0, [Run("L5", 31.0, 55.0, 0.9)])  # a 24 mm one does
    assert rule.committed[0][:3] == ("L5", 31.0, 55.0) and rule.committed[0].refinements == 1


def test_a_run_two_vertebral_periods_past_the_last_committed_level_is_not_the_next_level() -> None:
    rule = CommitRule(StreamingConfig(margin_mm=3.0, min_confidence=0.7, max_spacing_ratio=1.3), 18.0, 17.0)
    assert rule.max_spacing_mm == pytest.approx(45.5)  # 1.3 × (18 + 17) mm
    assert [c.level for c in rule.update(3.0, 60.0, [Run("L5", 30.0, 50.0, 0.9)])] == ["L5"]
    # the decoder calls the run at L3's place L4 (L4 itself was decoded as a gap): 70 mm on, not committed
    assert rule.update(6.0, 140.0, [Run("L5", 30.0, 50.0, 0.9), Run("L4", 100.0, 120.0, 0.9)]) == []
    assert rule.pending == "L4"
    # once L4 is decoded where it lies, one period on, it commits, and L3 after it
    runs = [Run("L5", 30.0, 50.0, 0.9), Run("L4", 65.0, 84.0, 0.9), Run("L3", 100.0, 120.0, 0.9)]
    assert [(c.level, c.start_mm) for c in rule.update(6.25, 145.0, runs)] == [("L4", 65.0), ("L3", 100.0)]
    # without the rule the misnamed run is committed as L4
    loose = CommitRule(
        StreamingConfig(margin_mm=3.0, min_confidence=0.7, max_spacing_ratio=100.0), 18.0, 17.0
    )
    loose.update(3.0, 60.0, [Run("L5", 30.0, 50.0, 0.9)])
    new = loose.update(6.0, 140.0, [Run("L5", 30.0, 50.0, 0.9), Run("L4", 100.0, 120.0, 0.9)])
    assert [(c.level, c.start_mm) for c in new] == [("L4", 100.0)]
    with pytest.raises(ConfigError, match="max_spacing_ratio"):
        StreamingConfig(max_spacing_ratio=1.0)


def test_after_the_first_commit_the_next_run_is_named_by_counting_not_by_the_decode() -> None:
    runs = [Run("L5", 30.0, 50.0, 0.9), Run("L4", 65.0, 84.0, 0.9), Run("L2", 100.0, 119.0, 0.85)]
    counted = CommitRule(StreamingConfig(margin_mm=3.0, min_confidence=0.7), 18.0, 17.0)
    new = counted.update(6.0, 125.0, runs)  # the decode calls L3's run L2: it is the third level all the same
    assert [(c.level, c.start_mm, c.confidence) for c in new] == [
        ("L5", 30.0, 0.9),
        ("L4", 65.0, 0.9),
        ("L3", 100.0, 0.85),
    ]
    assert counted.pending == "L2"
    # its extent follows only a run decoded under its own name
    counted.update(6.25, 130.0, [*runs[:2], Run("L2", 101.0, 121.0, 0.9)])
    assert counted.committed[2][:3] == ("L3", 100.0, 119.0) and counted.committed[2].refinements == 0
    counted.update(6.5, 135.0, [*runs[:2], Run("L3", 101.0, 121.0, 0.9)])
    assert counted.committed[2][:3] == ("L3", 101.0, 121.0) and counted.committed[2].refinements == 1
    # decoded names only: the misnamed run waits
    named = CommitRule(StreamingConfig(margin_mm=3.0, min_confidence=0.7, name_by_order=False), 18.0, 17.0)
    assert [c.level for c in named.update(6.0, 125.0, runs)] == ["L5", "L4"] and named.pending == "L3"
    # the first level is named as decoded (a partial scan may start anywhere)
    first = CommitRule(StreamingConfig(margin_mm=3.0, min_confidence=0.7), 18.0, 17.0)
    assert [c.level for c in first.update(2.0, 60.0, [Run("L3", 30.0, 50.0, 0.9)])] == ["L3"]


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
    with pytest.raises(ConfigError, match="check_from_mm"):
        StreamingConfig(check_from_mm=-5.0)


@pytest.fixture(scope="module")
def sim_scan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A paper-like simulated scan at the shipped bundle's frame size (a subject not in its training)."""
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.session import SimulationConfig, simulate_session

    path = tmp_path_factory.mktemp("stream") / "scan.mcap"
    subject = sample_subject(np.random.default_rng(2024), "S-stream", bmi=22.0)
    simulate_session(subject, path, config=SimulationConfig(frame_size=(128, 96)), seed=2024, session_id="s")
    return path


@pytest.fixture(scope="module")
def shipped() -> ModelBundle:
    return load_bundle(SHIPPED_BUNDLE)


@pytest.fixture(scope="module")
def scan(sim_scan: Path, shipped: ModelBundle) -> tuple[Session, SessionSignals]:
    session = open_session(sim_scan)
    return session, session_signals(session, shipped.frame_model, shipped.settings)


def _with_design(bundle: ModelBundle, name: str) -> ModelBundle:
    doc = dict(bundle.info.fusion_design or {}) | {"name": name}
    return replace(bundle, info=replace(bundle.info, fusion_design=doc))


def _levels(runs: tuple[Run, ...]) -> list[tuple[str, float, float]]:
    return [(r.level, r.start_mm, r.end_mm) for r in runs]


@pytest.mark.parametrize("design", DESIGNS)
def test_the_last_update_decodes_the_levels_analyze_acts_on_for_every_design(
    design: str, shipped: ModelBundle, scan: tuple[Session, SessionSignals]
) -> None:
    session, signals = scan
    bundle = _with_design(shipped, design)
    update = StreamingLocaliser(bundle).update(12.0, session, signals, final=True)
    methods = locate_levels(session, signals, bundle, "s", reliance=False, quality=check_signals(signals))
    trusted = by_trust(methods)[0]
    assert trusted.variant == "fusion" and trusted.design == design and trusted.fallback is None
    assert update.method == "fusion" and update.fallback is None
    assert _levels(update.runs) == [(lv.level, lv.start_mm, lv.end_mm) for lv in trusted.levels]
    assert [r.confidence for r in update.runs] == pytest.approx([lv.confidence for lv in trusted.levels])
    assert len(update.runs) == 5  # a whole paper-like scan: L5 … L1


def test_mid_scan_the_gated_design_pools_the_padded_single_posteriors(
    shipped: ModelBundle, scan: tuple[Session, SessionSignals]
) -> None:
    session, _ = scan
    assert shipped.design.name == "gated"
    assert session.pose is not None
    seen = session.until(int(session.pose.t_ns[0] + 7e9))  # 7 s in: about 110 mm of the scan
    signals = session_signals(seen, shipped.frame_model, shipped.settings)
    stream = StreamingLocaliser(shipped, StreamingConfig(check_from_mm=1e9))  # both inputs whatever they show
    probe = probe_position_mm(seen, signals)
    assert 80.0 < probe < 140.0
    posterior, _ = stream.posterior(signals, probe)
    assert posterior is not None and posterior.method == "fusion" and posterior.fallback is None
    single = []
    for modality in ("force", "us"):
        loc = shipped.localisers[modality]  # type: ignore[index]
        seq = stream_sequence(signals, modality)  # type: ignore[arg-type]
        assert seq is not None
        single.append(padded_probabilities(loc, seq, probe, stream.config, loc.temperature))
    expected = fuse(shipped.design, single[0], single[1], signals.grid.positions_mm)
    np.testing.assert_allclose(posterior.probabilities, expected)
    assert posterior.probabilities.shape == (7, signals.grid.n)  # the padding is not decoded


def test_a_failed_check_leaves_fusion_to_the_other_modality_once_acted_on(
    shipped: ModelBundle, scan: tuple[Session, SessionSignals]
) -> None:
    session, signals = scan
    # no ultrasound signal spans the whole probability range, and no pair of signals agrees that well
    check = SignalCheckConfig(min_contrast=1.0, min_agreement=1e6)
    update = StreamingLocaliser(shipped, signal_check=check).update(12.0, session, signals, final=True)
    methods = locate_levels(
        session, signals, shipped, "s", reliance=False, quality=check_signals(signals, check)
    )
    assert methods["fusion"].fallback == "force" and methods["us"].abstained
    assert (update.method, update.fallback) == ("fusion", "force") and "contrast" in update.note
    assert _levels(update.runs) == [(lv.level, lv.start_mm, lv.end_mm) for lv in methods["force"].levels]
    # mid-stream, before the signals span `check_from_mm`, the check does not act
    late = StreamingLocaliser(shipped, StreamingConfig(check_from_mm=1e9), signal_check=check)
    posterior, note = late.posterior(signals, probe_position_mm(session, signals))
    assert posterior is not None and posterior.fallback is None and note == ""
    # a missing ultrasound stream: fusion is the force localiser's, as offline
    no_us = replace(signals, us=None, missing={"us": "the session has no ultrasound frames"})
    update = StreamingLocaliser(shipped).update(12.0, session, no_us, final=True)
    assert (update.method, update.fallback) == ("fusion", "force")
    # both inputs failed: nothing is named, as offline
    none = SignalCheckConfig(min_band_fraction=1.0)
    stream = StreamingLocaliser(shipped, signal_check=none)
    update = stream.update(12.0, session, signals, final=True)
    assert update.method is None and update.runs == () and stream.committed == ()
    assert "force" in update.note and "ultrasound" in update.note
    quality = check_signals(signals, none)
    assert not any(m.ran for m in locate_levels(session, signals, shipped, "s", quality=quality).values())


def test_replayed_simulated_session_commits_behind_the_probe_and_agrees_with_offline(
    sim_scan: Path, shipped: ModelBundle
) -> None:
    from spinefuse.replay import FINAL_TOLERANCE_MM, ReplayOptions, replay_session

    result = replay_session(sim_scan, shipped, ReplayOptions(rate=0.0, update_every_s=0.25))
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
    names = [c.level for c in final]
    assert names[:2] == ["L5", "L4"] and names == ["L5", "L4", "L3", "L2", "L1"][: len(names)], names
    for c in final:  # correct at the end, and not committed long after the probe passed it
        start, end = truth[c.level]
        assert start is not None and end is not None
        inter = min(c.end_mm, end) - max(c.start_mm, start)
        assert inter / (max(c.end_mm, end) - min(c.start_mm, start)) > 0.5, (c, truth[c.level])
        assert c.committed_probe_mm - end < 45.0, (c, end)
    # the last update streamed the levels analyze reports; committed extents ended as offline's
    assert not result.region_rescored and result.stream_agrees_with_offline
    offline = {lv.level: lv for lv in result.offline["fusion"].levels}
    same, worst = result.stream_difference()
    assert same and worst is not None and worst <= FINAL_TOLERANCE_MM
    assert all(abs(c.centre_mm - offline[c.level].centre_mm) <= FINAL_TOLERANCE_MM for c in final)
    doc = result.to_dict()
    assert doc["updates"][-1]["committed"][0]["level"] == final[0].level
    assert {"probe_mm", "committed", "pending", "runs", "fallback"} <= doc["updates"][-1].keys()
    assert doc["offline_method"] == "fusion" and doc["stream_agrees_with_offline"] is True


def test_both_inputs_failing_alone_but_agreeing_still_stream_fusion_as_offline(
    shipped: ModelBundle, scan: tuple[Session, SessionSignals]
) -> None:
    session, signals = scan
    check = SignalCheckConfig(min_autocorrelation=1.0)  # no signal passes alone
    agreement = signals_agreement(signals, check)
    assert agreement is not None and agreement.agrees
    stream = StreamingLocaliser(shipped, signal_check=check)
    update = stream.update(12.0, session, signals, final=True)
    methods = locate_levels(
        session,
        signals,
        shipped,
        "s",
        reliance=False,
        quality=check_signals(signals, check),
        agreement=agreement,
    )
    assert methods["fusion"].on_agreement and methods["force"].abstained and methods["us"].abstained
    assert (update.method, update.fallback) == ("fusion", None) and "they agree" in update.note
    assert _levels(update.runs) == [(lv.level, lv.start_mm, lv.end_mm) for lv in methods["fusion"].levels]


def test_an_input_failing_alone_while_the_two_agree_streams_fusion_of_both_as_offline(
    shipped: ModelBundle, scan: tuple[Session, SessionSignals]
) -> None:
    session, signals = scan
    check = SignalCheckConfig(min_contrast=1.0)  # only the ultrasound has a contrast to fall short of
    quality = check_signals(signals, check)
    assert quality["force"].informative and not quality["us"].informative
    agreement = signals_agreement(signals, check)
    assert agreement is not None and agreement.agrees
    update = StreamingLocaliser(shipped, signal_check=check).update(12.0, session, signals, final=True)
    methods = locate_levels(
        session, signals, shipped, "s", reliance=False, quality=quality, agreement=agreement
    )
    assert methods["fusion"].on_agreement and methods["fusion"].fallback is None
    assert methods["us"].abstained and methods["force"].ran
    assert (update.method, update.fallback) == ("fusion", None) and "they agree" in update.note
    assert _levels(update.runs) == [(lv.level, lv.start_mm, lv.end_mm) for lv in methods["fusion"].levels]

"""`analyze_session`: the three methods on one recording, scores with labels, graceful degradation."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse import analyze as analyze_module
from spinefuse.analyze import AnalyzeOptions, analyze_session
from spinefuse.errors import RecordingError, SignalError
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import open_session
from spinefuse.io.fingerprint import input_sha256
from spinefuse.models.scoring import ScoringConfig


def test_three_methods_scored_against_the_labels(labelled_session: Path, tiny_bundle: Path) -> None:
    bundle = load_bundle(tiny_bundle)
    analysis = analyze_session(labelled_session, bundle, AnalyzeOptions(ScoringConfig(stride=2)))
    assert analysis.simulated and analysis.labels is not None
    assert analysis.input_sha256 == input_sha256(labelled_session)
    assert analysis.options["scoring"]["stride"] == 2
    hashes = {v: m["weights_sha256"] for v, m in analysis.models["localisers"].items()}
    assert hashes == {v: loc.weights_sha256 for v, loc in bundle.localisers.items()}
    pose = open_session(labelled_session).pose
    assert pose is not None
    lo, hi = pose.position_m.min(axis=0) - 1e-9, pose.position_m.max(axis=0) + 1e-9
    for variant, method in analysis.methods.items():
        assert method.ran and method.reason is None, variant
        assert method.localisation is not None
        assert method.localisation.classes.shape == analysis.positions_mm.shape
        assert method.scores is not None and method.scores.n_levels == 5
        for level in method.levels:
            assert level.start_mm <= level.centre_mm <= level.end_mm
            assert 0.0 <= level.confidence <= 1.0
            assert level.base_position_m is not None
            assert np.all(np.array(level.base_position_m) >= lo) and np.all(
                np.array(level.base_position_m) <= hi
            )
            if variant == "fusion":
                assert level.reliance is not None and sum(level.reliance.values()) == pytest.approx(1.0)
            else:
                assert level.reliance is None
    assert {"open", "hash", "signals", "localise", "signals.frame_scoring"} <= set(analysis.timings_s)
    assert analysis.software["spinefuse"]


def test_levels_are_decoded_in_order_and_low_confidence_ones_abstained(
    labelled_session: Path, tiny_bundle: Path
) -> None:
    from spinefuse.evaluate.levels import LEVELS
    from spinefuse.fusion.localiser import LocaliseConfig
    from spinefuse.report.document import report_dict
    from spinefuse.report.markdown import report_markdown

    bundle = load_bundle(tiny_bundle)
    # a threshold no confidence reaches: every level is abstained, reported, and none is found
    options = AnalyzeOptions(reliance=False, levels=LocaliseConfig(abstain_below=1.0))
    analysis = analyze_session(labelled_session, bundle, options)
    assert analysis.options["levels"]["abstain_below"] == 1.0
    doc = report_dict(analysis)
    for variant, method in analysis.methods.items():
        loc = method.localisation
        assert loc is not None and loc.constrained and loc.raw_classes is not None
        assert loc.temperature == bundle.localisers[variant].temperature != 1.0  # fitted at training
        names = [lv.level for lv in method.levels]
        assert names == [lv for lv in LEVELS if lv in names]  # the anatomical order, each once
        starts = [lv.start_mm for lv in method.levels]
        assert starts == sorted(starts) and all(lv.n_runs == 1 for lv in method.levels)
        assert method.levels and all(lv.abstained for lv in method.levels) and method.found == ()
        assert method.raw_scores is not None and method.raw_scores.n_levels == 5
        entry = doc["methods"][variant]
        assert entry["raw_classes"] == loc.raw_classes.tolist() and entry["decoded"] is True
        assert all(lv["abstained"] is True for lv in entry["levels"])
        assert entry["raw_scores"]["n_correct"] == method.raw_scores.n_correct
    md = report_markdown(analysis)
    assert md.count("(abstained) |") == sum(len(m.levels) for m in analysis.methods.values())
    assert "Abstained (low confidence): Fusion: " in md and "below 1.00 is abstained" in md


def test_base_position_is_where_the_probe_passed_the_centre(
    labelled_session: Path, tiny_bundle: Path
) -> None:
    from spinefuse.signals.grid import position_along_mm

    analysis = analyze_session(labelled_session, load_bundle(tiny_bundle), AnalyzeOptions(reliance=False))
    pose = open_session(labelled_session).pose
    assert pose is not None
    s = position_along_mm(analysis.signals.axis, pose, pose.t_ns)
    for method in analysis.methods.values():
        for level in method.levels:
            i = int(np.argmin(np.abs(s - level.centre_mm)))
            assert level.base_position_m == pytest.approx(tuple(pose.position_m[i]))
            assert abs(s[i] - level.centre_mm) < 1.0  # the probe passed within 1 mm of the centre


def test_without_frames_only_force_runs(
    labelled_session: Path, tiny_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    session = open_session(labelled_session)
    monkeypatch.setattr(analyze_module, "open_session", lambda *a, **k: replace(session, frames=None))
    analysis = analyze_session(labelled_session, load_bundle(tiny_bundle))
    assert analysis.methods["force"].ran
    for variant in ("us", "fusion"):
        method = analysis.methods[variant]
        assert not method.ran and "no ultrasound frames" in (method.reason or "")


def test_nothing_to_do_is_an_error(
    labelled_session: Path, tiny_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    session = open_session(labelled_session)
    monkeypatch.setattr(
        analyze_module, "open_session", lambda *a, **k: replace(session, frames=None, wrench=None)
    )
    with pytest.raises(SignalError, match="no method could run"):
        analyze_session(labelled_session, load_bundle(tiny_bundle))
    with pytest.raises(RecordingError):
        analyze_session(labelled_session.with_name("absent.mcap"), load_bundle(tiny_bundle))


@pytest.mark.external
def test_real_scan_with_a_recorded_probability_stream(external: Path, tiny_bundle: Path) -> None:
    analysis = analyze_session(external / "spine-us" / "Move_thread_output0.csv", load_bundle(tiny_bundle))
    assert not analysis.simulated and analysis.labels is None
    assert analysis.signals.us is not None and analysis.signals.us.source == "precomputed"
    assert all(m.ran and m.scores is None for m in analysis.methods.values())
    assert any("trained on SIMULATED" in w for w in analysis.warnings)

"""`analyze_session`: the three methods on one recording, scores with labels, graceful degradation."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse import analyze as analyze_module
from spinefuse.analyze import AnalyzeOptions, analyze_session, locate_levels
from spinefuse.errors import RecordingError, SignalError
from spinefuse.fusion.bundle import load_bundle
from spinefuse.fusion.designs import FusionDesign
from spinefuse.fusion.localiser import LocaliseConfig
from spinefuse.io import Session, open_session
from spinefuse.io.fingerprint import input_sha256
from spinefuse.io.session import ScalarTrack
from spinefuse.levels.scheme import lumbar_extents
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.report import report_dict, report_markdown
from spinefuse.signals.quality import SignalCheckConfig, check_signal
from spinefuse.signals.session import session_signals
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.session import SimulationConfig, simulate_session


def test_three_methods_scored_against_the_labels(labelled_session: Path, tiny_bundle: Path) -> None:
    bundle = load_bundle(tiny_bundle)
    off = SignalCheckConfig.preset("off")  # the tiny bundle's weak CNN may fail the check (tested below)
    analysis = analyze_session(
        labelled_session, bundle, AnalyzeOptions(ScoringConfig(stride=2), signal_check=off)
    )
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
    from spinefuse.fusion.localiser import LocaliseConfig
    from spinefuse.levels.scheme import LEVELS
    from spinefuse.report.document import report_dict
    from spinefuse.report.markdown import report_markdown

    bundle = load_bundle(tiny_bundle)
    # a threshold no confidence reaches: every level is abstained, reported, and none is found; fusion by
    # the paper's network, so that each method's temperature is its own localiser's
    options = AnalyzeOptions(
        reliance=False,
        levels=LocaliseConfig(abstain_below=1.0, fusion_design="early"),
        signal_check=SignalCheckConfig.preset("off"),
    )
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


def test_without_frames_us_cannot_run_and_fusion_gives_force_only(
    labelled_session: Path, tiny_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    session = open_session(labelled_session)
    monkeypatch.setattr(analyze_module, "open_session", lambda *a, **k: replace(session, frames=None))
    off = AnalyzeOptions(signal_check=SignalCheckConfig.preset("off"))
    analysis = analyze_session(labelled_session, load_bundle(tiny_bundle), off)
    force, us, fusion = (analysis.methods[v] for v in ("force", "us", "fusion"))
    assert force.ran and not us.ran and "no ultrasound frames" in (us.reason or "")
    assert fusion.ran and fusion.fallback == "force" and fusion.inputs_removed == ("us",)
    assert [lv._replace(reliance=None) for lv in fusion.levels] == list(force.levels)
    assert fusion.scores == force.scores
    assert "The ultrasound input is missing from the recording: fusion gives the force-only levels." in (
        report_markdown(analysis)
    )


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


def _range_text(span: tuple[float, float] | None, unit: str) -> str:
    assert span is not None
    lo, hi = span
    return f"{lo:.1f} {unit}" if lo == hi else f"{lo:.1f}–{hi:.1f} {unit}"


@pytest.mark.external
def test_real_scan_with_a_recorded_probability_stream(external: Path, tiny_bundle: Path) -> None:
    bundle = load_bundle(tiny_bundle)
    analysis = analyze_session(external / "spine-us" / "Move_thread_output0.csv", bundle)
    assert not analysis.simulated and analysis.labels is None
    assert analysis.signals.us is not None and analysis.signals.us.source == "precomputed"
    assert all((m.ran or m.abstained) and m.scores is None for m in analysis.methods.values())
    assert analysis.methods["fusion"].ran
    assert any("trained on SIMULATED" in w for w in analysis.warnings)
    # the authors' CNN probability oscillates with the scan's ~18 mm period: far below the trained spacing
    us = analysis.signal_quality["us"]
    assert us.informative and us.dominant_period_mm is not None and 15.0 < us.dominant_period_mm < 21.0
    assert analysis.scan is not None and analysis.scan.vertebral_period_mm is not None
    period, ranges = analysis.scan.vertebral_period_mm, bundle.trained_ranges
    assert 15.0 < period < 21.0 and ranges is not None
    expected = (
        f"vertebral period {period:.1f} mm ({analysis.scan.period_source}) is outside the trained range "
        f"{_range_text(ranges.vertebral_period_mm, 'mm')}"
    )
    assert any(w.startswith(expected) for w in analysis.warnings), analysis.warnings
    assert any(w.startswith("scan speed 5.0 mm/s is outside the trained range") for w in analysis.warnings)
    markdown = report_markdown(analysis)
    assert "## Signal check" in markdown and "| vertebral period [mm] |" in markdown


def _flat_probability(session: Session, value: float = 0.98) -> Session:
    """`session` with its frames replaced by a recorded probability stream of `value` on every frame (what
    a frame CNN saturated on another appearance gives)."""
    assert session.frames is not None
    t = session.frames.t_ns
    stream = ScalarTrack(t, np.full(len(t), value), "probability", "/us/probability")
    return replace(session, frames=None, probability=stream)


def test_a_saturated_probability_makes_us_only_abstain_and_fusion_use_force(
    labelled_session: Path, tiny_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    flat = _flat_probability(open_session(labelled_session))
    monkeypatch.setattr(analyze_module, "open_session", lambda *a, **k: flat)
    bundle = load_bundle(tiny_bundle)
    analysis = analyze_session(labelled_session, bundle)
    us_check, force_check = analysis.signal_quality["us"], analysis.signal_quality["force"]
    assert not us_check.informative and us_check.contrast == pytest.approx(0.0, abs=1e-9)
    assert force_check.informative and force_check.dominant_period_mm is not None
    us = analysis.methods["us"]
    assert us.abstained and not us.ran and us.levels == ()
    assert analysis.labels is not None
    labelled = len(lumbar_extents(analysis.labels))
    assert us.scores is not None and us.scores.n_levels == labelled > 0  # every labelled level: abstained
    assert us.scores.n_abstained == labelled and us.scores.n_correct == 0
    assert us.reason is not None and "contrast 0.000 < 0.05" in us.reason
    assert analysis.methods["force"].ran and analysis.methods["force"].inputs_removed == ()
    fusion = analysis.methods["fusion"]
    assert fusion.ran and fusion.inputs_removed == ("us",) and fusion.localisation is not None
    assert fusion.localisation.reliance is not None
    assert np.all(fusion.localisation.reliance["us"] == 0.0)
    # fusion degrades to its informative input: force-only's levels and scores, relying on force only
    force = analysis.methods["force"]
    assert fusion.fallback == "force" and force.scores is not None
    assert [lv._replace(reliance=None) for lv in fusion.levels] == list(force.levels)
    assert fusion.scores == force.scores and fusion.scores.n_levels == labelled
    assert np.array_equal(fusion.localisation.classes, force.localisation.classes)  # type: ignore[union-attr]
    assert all(lv.reliance is not None and lv.reliance["us"] == 0.0 for lv in fusion.levels)
    quiet = analyze_session(labelled_session, bundle, AnalyzeOptions(reliance=False)).methods["fusion"]
    assert quiet.fallback == "force" and quiet.localisation is not None
    assert quiet.localisation.reliance is None
    assert all(lv.reliance is None for lv in quiet.levels) and quiet.scores == force.scores
    assert any(
        w.startswith("not informative here: the ultrasound signal") and w.endswith("fusion uses force only")
        for w in analysis.warnings
    )
    markdown = report_markdown(analysis)
    assert "| ultrasound | not informative here | " in markdown
    assert "Abstained (no levels reported): the ultrasound signal shows no vertebral pattern" in markdown
    assert "not informative here (Signal check): fusion gives the force-only levels" in markdown
    doc = report_dict(analysis)
    assert doc["methods"]["us"]["abstained"] is True and doc["methods"]["us"]["levels"] == []
    assert doc["methods"]["fusion"]["inputs_removed"] == ["us"]
    assert doc["methods"]["fusion"]["fallback"] == "force"
    assert doc["signal_check"]["signals"]["us"]["informative"] is False
    assert doc["signal_check"]["signals"]["force"]["informative"] is True
    assert doc["scan_ranges"]["trained"] == bundle.info.trained_ranges
    # with the check off the flat signal is used as before, and the report says so
    off = analyze_session(
        labelled_session, bundle, AnalyzeOptions(signal_check=SignalCheckConfig.preset("off"))
    )
    assert all(m.ran and not m.inputs_removed for m in off.methods.values())
    assert not off.signal_quality["us"].informative
    assert any("the signal check is off, so it is used anyway" in w for w in off.warnings)


def test_fusion_designs_pool_the_single_modalities_or_run_their_network(
    labelled_session: Path, tiny_bundle: Path, tmp_path: Path
) -> None:
    import json
    import shutil

    bundle = load_bundle(tiny_bundle)
    recorded = bundle.info.fusion_design
    assert recorded is not None and recorded["name"] == bundle.design.name
    assert set(recorded["validation"]["candidates"]) == {"early", "early-dropout", "late", "gated"}
    assert (tiny_bundle / "fusion_dropout.safetensors").is_file()
    # the early-dropout network is kept and loaded whichever design was chosen, so every design can run
    assert recorded["checkpoint"] == "fusion_dropout.safetensors" and bundle.design_localiser is not None
    for name in ("early", "late", "gated"):
        doc = json.loads((tiny_bundle / "bundle.json").read_text())
        doc["fusion_design"]["name"] = name
        copy = tmp_path / name
        shutil.copytree(tiny_bundle, copy)
        (copy / "bundle.json").write_text(json.dumps(doc))
        assert load_bundle(copy).design_localiser is not None, name
    off = SignalCheckConfig.preset("off")
    # a late pool that weighs US by 0 is force-only
    force_only = replace(
        bundle, info=replace(bundle.info, fusion_design=FusionDesign("late", weights=(1.0, 0.0)).to_dict())
    )
    analysis = analyze_session(
        labelled_session, force_only, AnalyzeOptions(signal_check=off), designs=("early", "early-dropout")
    )
    fusion, force = analysis.methods["fusion"], analysis.methods["force"]
    assert fusion.design == "late" and fusion.fallback is None and fusion.localisation is not None
    assert force.localisation is not None
    assert np.allclose(fusion.localisation.probabilities, force.localisation.probabilities)
    assert np.array_equal(fusion.localisation.classes, force.localisation.classes)
    assert fusion.scores == force.scores
    # reliance: removing US leaves force's posterior (no drop); removing force leaves US's
    assert fusion.localisation.reliance is not None
    assert np.allclose(fusion.localisation.reliance["us"], 0.0, atol=1e-12)
    # the designs asked for besides run on the same signals, each its own network
    assert set(analysis.designs) == {"early", "early-dropout"}
    assert analysis.designs["early"].design == "early" and analysis.designs["early"].scores is not None
    early = analyze_session(
        labelled_session,
        bundle,
        AnalyzeOptions(signal_check=off, levels=LocaliseConfig(fusion_design="early")),
    ).methods["fusion"]
    assert early.scores == analysis.designs["early"].scores
    assert report_dict(analysis)["methods"]["fusion"]["design"] == "late"
    # a design asked for instead of the bundle's runs with the parameters the bundle fitted on validation
    gated = FusionDesign("gated", weights=(1.0, 0.0), gate=(0.0, 4.0)).to_dict()
    asked = analyze_session(
        labelled_session,
        replace(bundle, info=replace(bundle.info, fusion_design=gated)),
        AnalyzeOptions(signal_check=off, levels=LocaliseConfig(fusion_design="late")),
    ).methods["fusion"]
    assert asked.design == "late" and asked.scores == force.scores


def test_fusion_abstains_when_neither_signal_is_informative(
    labelled_session: Path, tiny_bundle: Path
) -> None:
    session = _flat_probability(open_session(labelled_session))
    bundle = load_bundle(tiny_bundle)
    signals = session_signals(session, bundle.frame_model, bundle.settings)
    quality = {
        "force": check_signal(np.full(signals.grid.n, 0.3), 1.0, "force"),
        "us": check_signal(signals.us.values if signals.us else [], 1.0, "us"),
    }
    methods = locate_levels(session, signals, bundle, "scan", quality=quality)
    assert all(m.abstained and not m.ran for m in methods.values())
    reason = methods["fusion"].reason or ""
    assert reason.startswith("neither input carries a vertebral pattern, so fusion cannot run")
    assert "force signal" in reason and "ultrasound signal" in reason


def test_an_18_mm_vertebral_period_is_warned_about(tiny_bundle: Path, tmp_path: Path) -> None:
    """A simulated scan of a subject whose spinous processes lie 18 mm apart (a phantom's spacing)."""
    subject = sample_subject(np.random.default_rng(7), "S-18mm")
    first = subject.vertebrae[0].centre_mm
    subject = replace(
        subject,
        vertebrae=tuple(
            replace(v, centre_mm=first + 18.0 * i, extent_mm=9.0) for i, v in enumerate(subject.vertebrae)
        ),
    )
    path = tmp_path / "s18.mcap"
    simulate_session(subject, path, config=SimulationConfig(frame_size=(48, 36)), seed=7, session_id="s18")
    bundle = load_bundle(tiny_bundle)
    analysis = analyze_session(path, bundle)
    assert analysis.scan is not None and analysis.scan.vertebral_period_mm is not None
    assert analysis.scan.vertebral_period_mm == pytest.approx(18.0, abs=1.5)
    ranges = bundle.trained_ranges
    assert ranges is not None and ranges.vertebral_period_mm is not None
    trained = _range_text(ranges.vertebral_period_mm, "mm")
    period = analysis.scan.vertebral_period_mm
    warning = next(w for w in analysis.warnings if w.startswith("vertebral period"))
    assert (
        f"vertebral period {period:.1f} mm" in warning and f"outside the trained range {trained}" in warning
    )
    assert not any(w.startswith(("scan speed", "frame width")) for w in analysis.warnings)  # as trained
    markdown = report_markdown(analysis)
    assert "| vertebral period [mm] |" in markdown and "no: outside" in markdown


def test_an_old_bundle_says_its_ranges_are_unknown(labelled_session: Path, tiny_bundle: Path) -> None:
    bundle = load_bundle(tiny_bundle)
    old = replace(bundle, info=replace(bundle.info, trained_ranges=None))
    analysis = analyze_session(labelled_session, old)
    assert analysis.trained_ranges is None
    assert "trained ranges unknown: the model bundle does not record the conditions it was trained on" in (
        analysis.warnings
    )
    assert "Trained ranges unknown" in report_markdown(analysis)


def test_the_recording_is_hashed_beside_frame_scoring_and_its_error_reaches_the_caller(
    labelled_session: Path, tiny_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import threading

    threads: list[str] = []

    def unreadable(path: Path) -> str:
        threads.append(threading.current_thread().name)
        raise RecordingError(path, "cannot be read (disk error)")

    monkeypatch.setattr(analyze_module, "input_sha256", unreadable)
    with pytest.raises(RecordingError, match="disk error"):
        analyze_session(labelled_session, load_bundle(tiny_bundle))
    assert len(threads) == 1 and threads[0].startswith("spinefuse-hash")


def test_fusion_reads_both_signals_when_neither_passes_alone_but_they_agree(
    labelled_session: Path, tiny_bundle: Path
) -> None:
    bundle = load_bundle(tiny_bundle)
    # no autocorrelation peak reaches 1; the tiny fixture's ultrasound has 0.59 of its power in the band
    no_signal_alone = SignalCheckConfig(min_autocorrelation=1.0, min_band_fraction=0.5)
    analysis = analyze_session(labelled_session, bundle, AnalyzeOptions(signal_check=no_signal_alone))
    agreement = analysis.signal_agreement
    assert agreement is not None and agreement.acted_on and agreement.agrees
    assert agreement.statistic > no_signal_alone.min_agreement
    force, us, fusion = (analysis.methods[m] for m in ("force", "us", "fusion"))
    assert force.abstained and us.abstained and not force.ran and not us.ran
    assert fusion.ran and fusion.on_agreement and fusion.fallback is None and fusion.inputs_removed == ()
    # fusion then reads what it reads with the check off: both inputs, nothing removed
    off = analyze_session(
        labelled_session, bundle, AnalyzeOptions(signal_check=SignalCheckConfig.preset("off"))
    )
    assert fusion.localisation is not None and off.methods["fusion"].localisation is not None
    assert np.array_equal(fusion.localisation.classes, off.methods["fusion"].localisation.classes)
    assert fusion.scores == off.methods["fusion"].scores
    assert any(
        w.startswith("fusion reads both signals: neither passes alone, but they agree")
        for w in analysis.warnings
    )
    doc = report_dict(analysis)
    assert doc["methods"]["fusion"]["on_agreement"] is True
    assert doc["signal_check"]["agreement"]["agrees"] is True
    markdown = report_markdown(analysis)
    assert "Fusion reads both signals when one or neither passes alone but they agree." in markdown
    assert "Neither input passes the signal check alone; fusion reads both because they agree" in markdown
    # with an agreement they cannot reach, fusion abstains with the others
    unreachable = replace(no_signal_alone, min_agreement=1e6)
    refused = analyze_session(labelled_session, bundle, AnalyzeOptions(signal_check=unreachable))
    assert refused.methods["fusion"].abstained and not refused.methods["fusion"].ran
    assert any(
        w.startswith("fusion abstains: the force and ultrasound signals do not agree")
        for w in refused.warnings
    )


@pytest.mark.parametrize("failing", ["force", "us"])
def test_fusion_reads_an_input_that_fails_alone_when_the_two_agree(
    labelled_session: Path, tiny_bundle: Path, failing: str
) -> None:
    from spinefuse.levels.scheme import MODALITY_NAMES
    from spinefuse.signals.session import check_signals, signals_agreement

    session = open_session(labelled_session)
    bundle = load_bundle(tiny_bundle)
    signals = session_signals(session, bundle.frame_model, bundle.settings)
    # both pass alone (the tiny fixture's ultrasound is faint: contrast 0.045); then one is failed by hand
    check = SignalCheckConfig(min_autocorrelation=-1.0, min_band_fraction=0.5, min_contrast=0.0)
    quality = check_signals(signals, check)
    assert all(q.informative for q in quality.values()), [q.reason for q in quality.values()]
    quality[failing] = replace(quality[failing], informative=False, reason=f"{failing} fails (test)")
    agreement = signals_agreement(signals, check)
    assert agreement is not None and agreement.acted_on and agreement.agrees
    kept = "us" if failing == "force" else "force"
    read = locate_levels(session, signals, bundle, "s", quality=quality, agreement=agreement)
    unchecked = locate_levels(session, signals, bundle, "s")
    assert read[failing].abstained and not read[failing].ran and read[kept].ran  # single methods as before
    fusion = read["fusion"]
    assert fusion.on_agreement and fusion.fallback is None and fusion.inputs_removed == ()
    assert fusion.localisation is not None and unchecked["fusion"].localisation is not None
    assert np.array_equal(fusion.localisation.classes, unchecked["fusion"].localisation.classes)
    assert fusion.levels == unchecked["fusion"].levels
    # when they do not agree, fusion gives the passing modality's own localiser's levels, as before
    apart = locate_levels(
        session, signals, bundle, "s", quality=quality, agreement=replace(agreement, agrees=False)
    )
    assert apart["fusion"].fallback == kept and apart["fusion"].inputs_removed == (failing,)
    assert not apart["fusion"].on_agreement
    assert [lv.centre_mm for lv in apart["fusion"].levels] == [lv.centre_mm for lv in read[kept].levels]
    warnings = analyze_module._check_warnings(quality, True, agreement)
    assert any(w.endswith("fusion reads it, as the signals agree") for w in warnings)
    assert any(w.startswith("fusion reads both signals: one does not pass alone") for w in warnings)
    alone = analyze_module._check_warnings(quality, True, replace(agreement, agrees=False))
    assert not any(w.startswith("fusion abstains") for w in alone)  # it falls back, it does not abstain
    assert any(w.endswith(f"fusion uses {MODALITY_NAMES[kept]} only") for w in alone)


def test_the_report_names_the_input_fusion_read_on_agreement(
    labelled_session: Path, tiny_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from spinefuse.signals import session as session_module

    check = SignalCheckConfig(min_autocorrelation=-1.0, min_band_fraction=0.5, min_contrast=0.0)
    real_check = session_module.check_signals

    def us_fails(signals: object, config: SignalCheckConfig) -> dict[str, object]:
        quality = real_check(signals, config)  # type: ignore[arg-type]
        quality["us"] = replace(quality["us"], informative=False, reason="the ultrasound fails (test)")
        return quality  # type: ignore[return-value]

    monkeypatch.setattr(analyze_module, "check_signals", us_fails)
    analysis = analyze_session(labelled_session, load_bundle(tiny_bundle), AnalyzeOptions(signal_check=check))
    assert analysis.methods["fusion"].on_agreement and analysis.methods["us"].abstained
    markdown = report_markdown(analysis)
    assert "The ultrasound signal does not pass the signal check alone; fusion reads both" in markdown
    assert "Neither input passes" not in markdown


def test_agreement_is_not_acted_on_for_filters_its_threshold_was_not_set_for(
    labelled_session: Path, tiny_bundle: Path
) -> None:
    from spinefuse.signals.session import signals_agreement
    from spinefuse.signals.settings import SignalSettings

    session = open_session(labelled_session)
    bundle = load_bundle(tiny_bundle)
    spatial = session_signals(session, bundle.frame_model, SignalSettings.preset("spatial"))
    authors = session_signals(session, bundle.frame_model, SignalSettings.preset("authors-code"))
    found, other = signals_agreement(spatial), signals_agreement(authors)
    assert found is not None and found.acted_on
    assert other is not None and not other.acted_on
    # without one of the two signals there is nothing to agree
    assert signals_agreement(replace(spatial, us=None)) is None
    methods = locate_levels(
        session,
        authors,
        bundle,
        "scan",
        quality={m: check_signal([], 1.0, m) for m in ("force", "us")},  # type: ignore[misc]
        agreement=other,
    )
    assert methods["fusion"].abstained

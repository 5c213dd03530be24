"""The force convention: one simulated scan rewritten with the other sign convention and other sensor
mounting yaws gives the same corrected force signal and the same levels; a declaration wins and a
contradiction warns."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from scipy.spatial.transform import Rotation

from spinefuse.analyze import AnalyzeOptions, analyze_session
from spinefuse.errors import ConfigError
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import Session, open_session
from spinefuse.io.writer import SessionWriter
from spinefuse.report import report_dict
from spinefuse.report.content import Heading, Table, report_blocks
from spinefuse.signals.convention import (
    ConventionConfig,
    Evidence,
    check_choice,
    decide,
    friction_evidence,
    lag_evidence,
)
from spinefuse.signals.force import ForceSignal, force_signal
from spinefuse.signals.force_convention import session_force_convention
from spinefuse.signals.settings import SignalSettings

FloatArray = npt.NDArray[np.float64]


def _rewrite(
    session: Session,
    path: Path,
    *,
    sensor_from_probe: Rotation | None = None,
    pose_turn_deg: float = 0.0,
    negate: bool = False,
    sensor: dict[str, Any] | None = None,
) -> Path:
    """`session`'s pose and wrench (no frames) written to `path`: the force (and torque) turned into the
    sensor frame by `sensor_from_probe`, negated for the applied convention, the pose's orientation turned
    by `pose_turn_deg` about the probe z, the metadata's `sensor` object updated with `sensor`."""
    assert session.pose is not None and session.wrench is not None
    force, torque = session.wrench.force_n.copy(), session.wrench.torque_nm.copy()
    if sensor_from_probe is not None:
        force, torque = sensor_from_probe.apply(force), sensor_from_probe.apply(torque)
    if negate:
        force, torque = -force, -torque
    quat = session.pose.orientation_xyzw
    if pose_turn_deg:
        quat = (Rotation.from_quat(quat) * Rotation.from_euler("z", pose_turn_deg, degrees=True)).as_quat()
    metadata = dict(session.metadata)
    metadata["sensor"] = dict(metadata.get("sensor", {})) | (sensor or {})
    labels = session.labels.to_dict() if session.labels is not None else None
    with SessionWriter(path, metadata=metadata, labels=labels) as w:
        w.write_pose(session.pose.t_ns, session.pose.position_m, quat)
        w.write_wrench(session.wrench.t_ns, force, torque)
    return path


def _turn(deg: float) -> Rotation:
    return Rotation.from_euler("z", deg, degrees=True)


@pytest.fixture(scope="module")
def scan(labelled_session: Path) -> Session:
    return open_session(labelled_session)


@pytest.fixture(scope="module")
def variants(scan: Session, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same scan as the simulator wrote it and rewritten in other conventions and mountings."""
    folder = tmp_path_factory.mktemp("conventions")
    inverse = {deg: _turn(deg).inv() for deg in (90.0, 180.0, 270.0)}
    return {
        "as written": _rewrite(scan, folder / "reaction.mcap"),
        "applied": _rewrite(scan, folder / "applied.mcap", negate=True),
        "pose says yaw 90": _rewrite(
            scan, folder / "pose90.mcap", sensor_from_probe=inverse[90.0], pose_turn_deg=90
        ),
        "pose says yaw 180, applied": _rewrite(
            scan, folder / "pose180.mcap", sensor_from_probe=inverse[180.0], pose_turn_deg=180, negate=True
        ),
        "metadata yaw 90": _rewrite(
            scan, folder / "meta90.mcap", sensor_from_probe=inverse[90.0], sensor={"mounting_yaw_deg": 90.0}
        ),
        "metadata yaw 270, applied": _rewrite(
            scan,
            folder / "meta270.mcap",
            sensor_from_probe=inverse[270.0],
            negate=True,
            sensor={"mounting_yaw_deg": 270.0},
        ),
        "undeclared yaw 180": _rewrite(scan, folder / "yaw180.mcap", sensor_from_probe=inverse[180.0]),
    }


def _signal(path: Path, **kwargs: Any) -> ForceSignal:
    return force_signal(open_session(path), config=SignalSettings().force, **kwargs)


def test_the_simulator_writes_the_reaction_convention(variants: dict[str, Path]) -> None:
    decision = _signal(variants["as written"]).convention
    assert decision is not None
    assert decision.decision == "reaction" and decision.source == "evidence"
    lag = next(e for e in decision.evidence if e.name == "lag")
    assert lag.strength == "strong" and lag.figure < -0.4  # normal force up where the reaction pushes back
    assert decision.strength in ("strong", "contradicting")


@pytest.mark.parametrize(
    "name",
    [
        "applied",
        "pose says yaw 90",
        "pose says yaw 180, applied",
        "metadata yaw 90",
        "metadata yaw 270, applied",
        "undeclared yaw 180",
    ],
)
def test_every_convention_and_mounting_gives_the_same_force_signal(
    variants: dict[str, Path], name: str
) -> None:
    reference = _signal(variants["as written"])
    other = _signal(variants[name])
    assert other.convention is not None
    expected = "reaction" if name in ("pose says yaw 90", "metadata yaw 90") else "applied"
    assert other.convention.decision == expected, other.convention.summary()
    assert other.convention.source == "evidence"
    np.testing.assert_array_equal(other.valid, reference.valid)
    # exact rewrites agree to rounding; an undeclared 180° turn also mixes in the normal force through the
    # small tilt of the fitted axis out of the probe's xy plane
    tolerance = 0.05 if name == "undeclared yaw 180" else 1e-6
    assert float(np.nanmax(np.abs(other.values - reference.values))) <= tolerance


def test_every_variant_gives_the_same_levels(variants: dict[str, Path], tiny_bundle: Path) -> None:
    """The force-only localiser of a small trained bundle sees the same signal, so it gives the same
    per-sample classes and levels; fed the uncorrected sign, its output changes."""
    bundle = load_bundle(tiny_bundle)

    def localise(path: Path, convention: str = "auto") -> Any:
        options = AnalyzeOptions(reliance=False, force_convention=convention)  # type: ignore[arg-type]
        method = analyze_session(path, bundle, options).methods["force"]
        assert method.ran and method.localisation is not None
        return method

    reference = localise(variants["as written"])
    exact_diff = 0.0
    ref_levels = [(lv.level, lv.start_mm, lv.end_mm) for lv in reference.levels]
    for name, path in variants.items():
        other = localise(path)
        p_diff = float(
            np.max(np.abs(other.localisation.probabilities - reference.localisation.probabilities))
        )
        if name == "undeclared yaw 180":  # the signal agrees within 0.05 (see above)
            assert p_diff < 0.1, name
            assert np.mean(other.localisation.classes == reference.localisation.classes) > 0.95, name
            assert {lv.level for lv in other.levels} == {lv[0] for lv in ref_levels}, name
        else:
            assert p_diff < 1e-4, name
            exact_diff = max(exact_diff, p_diff)
            np.testing.assert_array_equal(other.localisation.classes, reference.localisation.classes)
            assert [(lv.level, lv.start_mm, lv.end_mm) for lv in other.levels] == ref_levels, name
    uncorrected = localise(variants["applied"], "reaction")
    wrong = np.max(np.abs(uncorrected.localisation.probabilities - reference.localisation.probabilities))
    # the localiser does respond to the sign the correction fixes (a small bundle, a small response:
    # 3.5e-4 measured, against 0 for the exact rewrites)
    assert wrong > 1e-5 and wrong > 10.0 * exact_diff


def test_a_declaration_wins_and_a_contradiction_warns(
    variants: dict[str, Path], caplog: pytest.LogCaptureFixture
) -> None:
    auto = _signal(variants["as written"])
    with caplog.at_level(logging.WARNING, logger="spinefuse"):
        declared = _signal(variants["as written"], convention="applied")
    assert declared.convention is not None
    assert declared.convention.decision == "applied" and declared.convention.source == "declared"
    assert declared.convention.declared_from == "option" and declared.convention.contradicts_declared
    assert declared.convention.evidence_decision == "reaction"
    warning = next(w for w in declared.warnings if "declared 'applied'" in w)
    assert "points to 'reaction'" in warning and warning in caplog.text
    # the declared flip is used: percentiles of −x are those of x mirrored, so the signal is 1 − v
    np.testing.assert_allclose(declared.values, 1.0 - auto.values, atol=1e-9)
    agreeing = _signal(variants["applied"], convention="applied")
    assert agreeing.convention is not None and not agreeing.convention.contradicts_declared
    assert not any("force convention" in w for w in agreeing.warnings)


def test_the_metadata_declares_and_the_option_overrides_it(scan: Session, tmp_path: Path) -> None:
    path = _rewrite(scan, tmp_path / "declared.mcap", negate=True, sensor={"force_convention": "reaction"})
    session = open_session(path)
    from_metadata = session_force_convention(session)
    assert from_metadata.decision == "reaction" and from_metadata.declared_from == "metadata"
    assert from_metadata.evidence_decision == "applied" and from_metadata.contradicts_declared
    assert any("declared 'reaction' (metadata)" in w for w in from_metadata.warnings)
    option = session_force_convention(session, convention="applied")
    assert option.decision == "applied" and option.declared_from == "option" and not option.warnings
    bad = _rewrite(scan, tmp_path / "bad.mcap", sensor={"force_convention": "upside-down"})
    with pytest.raises(ConfigError, match="force_convention"):
        session_force_convention(open_session(bad))


def test_analysis_records_the_convention(variants: dict[str, Path], tiny_bundle: Path) -> None:
    analysis = analyze_session(
        variants["applied"],
        load_bundle(tiny_bundle),
        AnalyzeOptions(reliance=False, force_convention="reaction"),
    )
    assert analysis.options["force_convention"] == "reaction"
    force = analysis.signals.force
    assert force is not None and force.config["convention"]["decision"] == "reaction"
    assert force.config["convention"]["contradicts_declared"] is True
    assert any("declared 'reaction' (option)" in w for w in analysis.warnings)
    doc = report_dict(analysis)
    assert doc["signals"]["force"]["config"]["convention"]["evidence_decision"] == "applied"
    blocks = report_blocks(analysis)
    at = next(i for i, b in enumerate(blocks) if isinstance(b, Heading) and b.text == "Force convention")
    table = blocks[at + 2]
    assert isinstance(table, Table) and [row[0] for row in table.rows] == ["friction", "lag"]
    with pytest.raises(ConfigError, match="--force-convention"):
        AnalyzeOptions(force_convention="sideways")  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------- evidence alone


def test_friction_is_the_apparent_coefficient_and_never_strong() -> None:
    config = ConventionConfig()
    steady = np.ones(300, dtype=bool)
    normal = np.full(300, 10.0)
    rng = np.random.default_rng(0)
    along = -0.5 + 0.05 * rng.standard_normal(300)  # friction of 0.5 N against the travel at 10 N
    evidence = friction_evidence(along, normal, steady, config)
    assert evidence.figure == pytest.approx(-0.05, abs=0.002)
    assert evidence.implies == "reaction" and evidence.strength == "weak"
    flipped = friction_evidence(-along, normal, steady, config)
    assert flipped.implies == "applied"
    tiny = friction_evidence(along * 0.01, normal, steady, config)
    assert tiny.strength == "none" and tiny.implies is None


def test_lag_is_the_correlation_of_normal_and_along_travel_force() -> None:
    config = ConventionConfig()
    s = np.arange(400.0)
    slope = np.sin(2 * np.pi * s / 35.0)
    steady = np.ones(400, dtype=bool)
    evidence = lag_evidence(-slope, 0.8 * slope, steady, config)  # reaction: along = −F sinθ, ΔF ∝ slope
    assert evidence.figure == pytest.approx(-1.0) and evidence.implies == "reaction"
    assert evidence.strength == "strong"
    noise = np.random.default_rng(1).standard_normal(400)
    weak = lag_evidence(-slope + 3.0 * noise, slope, steady, config)
    assert weak.strength in ("weak", "none") and abs(weak.figure) < 0.4


def test_decide_combines_scores() -> None:
    strong_r = Evidence("lag", -0.9, "", "reaction", "strong", "")
    weak_a = Evidence("friction", 0.03, "", "applied", "weak", "")
    none = Evidence("friction", 0.001, "", None, "none", "")
    assert decide((strong_r, none)).strength == "strong"
    mixed = decide((strong_r, weak_a))
    assert mixed.decision == "reaction" and mixed.strength == "contradicting" and mixed.warnings
    weak = decide((weak_a, none))
    assert weak.decision == "applied" and weak.strength == "weak" and weak.warnings
    nothing = decide((none,))
    assert nothing.decision == "reaction" and nothing.source == "default" and nothing.sign == 1.0
    assert decide((strong_r,), "applied", "option").sign == -1.0
    assert check_choice("auto") == "auto"
    with pytest.raises(ConfigError):
        check_choice("both")


# ------------------------------------------------------------------------- nulls and verification


def test_lag_evidence_is_tested_against_circular_shifts() -> None:
    """The lag's verdict comes from the recording's own null; its p-value and 5 % threshold are recorded.
    Unrelated band-limited forces with a large |r| by chance stay undecided."""
    from spinefuse.signals.nulls import Chain, chain_noise

    config = ConventionConfig()
    rng = np.random.default_rng(4)
    s = np.arange(260.0)
    gaps = np.cumsum(36.0 * (1 + 0.08 * rng.standard_normal(12)))
    slope = np.sum([np.exp(-0.5 * ((s - g) / 6.0) ** 2) * (s - g) for g in gaps], axis=0)  # irregular
    steady = np.ones(s.size, dtype=bool)
    related = lag_evidence(-slope, slope + 0.2 * rng.standard_normal(s.size), steady, config)
    assert related.strength == "strong" and related.implies == "reaction"
    assert related.p_value is not None and related.p_value <= config.strong_fpr
    assert related.null_threshold is not None and related.null_threshold < abs(related.figure)
    assert related.to_dict()["null"].startswith("circular shifts")
    chain = Chain("band", 1 / 15.0, 1 / 80.0)
    a, b = chain_noise(260, 2, chain, seed=1)
    unrelated = lag_evidence(a, b, steady, config)
    assert unrelated.p_value is not None and unrelated.p_value > config.fpr
    assert unrelated.strength == "none" and unrelated.implies is None
    short = lag_evidence(a[:30], b[:30], steady[:30], config)
    assert short.strength == "none" and "too short" in short.detail
    with pytest.raises(ConfigError):
        ConventionConfig(fpr=0.01, strong_fpr=0.05)


def test_a_decision_is_unverified_without_a_ground_truth() -> None:
    strong_r = Evidence("lag", -0.9, "", "reaction", "strong", "")
    decision = decide((strong_r,))
    assert not decision.verified and decision.verification == "unverified" and decision.truth is None
    assert "unverified" in decision.summary() and "physical model" in decision.evidence_basis
    doc = decision.to_dict()
    assert doc["verified"] is False and doc["verification"] == "unverified" and doc["truth"] is None
    assert doc["evidence_basis"] == decision.evidence_basis
    assert decision.with_truth("reaction").verified
    wrong = decision.with_truth("applied")
    assert not wrong.verified and wrong.verification == "contradicted" and "contradicted" in wrong.summary()
    assert decide((strong_r,), "applied", "option").evidence_basis == "a declaration"
    with pytest.raises(ConfigError):
        decision.with_truth("sideways")  # type: ignore[arg-type]


def test_the_real_scan_decision_is_unverified(external: Path) -> None:
    """The real robotic scan has no label of its sensor's convention: the decision (applied, from the
    lag) rests on a physical model and says so."""
    session = open_session(external / "spine-us" / "Move_thread_output0.csv")
    decision = session_force_convention(session, SignalSettings().force)
    assert decision.decision == "applied" and decision.source == "evidence"
    assert not decision.verified and decision.verification == "unverified"
    assert "unverified" in decision.summary() and decision.to_dict()["verified"] is False
    lag = next(e for e in decision.evidence if e.name == "lag")
    assert lag.p_value is not None and lag.p_value <= ConventionConfig().fpr

"""`analyze`: one recording → signals → force-only, US-only and fusion level localisation → scores.

The pipeline of README.md ("Layout") for one session, with what each stage took. Nothing here writes files
(`spinefuse.report` does). A method that cannot run on the session (a missing stream, a missing model)
is kept with the reason, and the others still run.

Fusion combines its inputs as the bundle's design says (`fusion.designs`, chosen on validation: the paper's
early MS-TCN, that network trained with modality dropout, or a late or gated pool of the force and US
localisers' calibrated posteriors); `LocaliseConfig.fusion_design` overrides it.

Before a modality is used its signal is checked for a vertebral pattern (`signals.quality`): a method
reading only a signal that fails abstains (no levels, the reason with the measured figures). Fusion reads
both signals when one or both fail if the two agree with each other (`signals.quality.check_agreement`:
patterns from different physics that line up; `MethodResult.on_agreement`). Otherwise, with one failed it
gives the other modality's own localiser's levels (`MethodResult.fallback`; likewise when the recording
lacks one of the two streams), and with both failed it abstains. The recording's vertebral period, scan
speed, frame size and scan length are compared with the ranges the bundle was trained on
(`fusion.ranges`); each figure outside gets a warning.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from .arrays import FloatArray
from .errors import SignalError
from .evaluate.levels import abstained_scores, score_session
from .fusion.bundle import ModelBundle
from .fusion.designs import DesignName, FusionDesign, fuse
from .fusion.localiser import Localisation, LocaliseConfig, Localiser, localisation_of, localise
from .fusion.ranges import RangeCheckConfig, range_warnings, scan_figures
from .fusion.sequence import CHANNEL_NAMES, CHANNELS, Sequence1D, signals_sequence
from .imports import import_in_background
from .io import OpenOptions, Session, open_session
from .io.fingerprint import input_sha256
from .levels.scheme import MODALITY_NAMES, TRUSTED_FIRST, Method
from .models.scoring_config import ScoringConfig
from .notice import SIMULATED
from .progress import StageProgress
from .results import Analysis, LevelResult, MethodResult
from .signals.convention import ConventionChoice, check_choice
from .signals.grid import position_along_mm
from .signals.quality import SignalAgreement, SignalCheckConfig, SignalQuality, dominant_period
from .signals.session import SessionSignals, check_signals, session_signals, signals_agreement
from .versions import software_versions


@dataclass(frozen=True)
class AnalyzeOptions:
    """Settings of an analysis besides the models (which bring their own signal settings)."""

    scoring: ScoringConfig = field(default_factory=ScoringConfig)
    reliance: bool = True
    """Measure which input the fusion prediction relied on (two extra forward passes)."""
    levels: LocaliseConfig = field(default_factory=LocaliseConfig)
    """Decoding under the anatomical order, calibration and the abstention threshold."""
    force_convention: ConventionChoice = "auto"
    """Sign convention of the along-spine force: 'auto' (from the recording's physics, or its metadata's
    `sensor.force_convention`), 'reaction' or 'applied' (declared; `signals.convention`)."""
    signal_check: SignalCheckConfig = field(default_factory=SignalCheckConfig)
    """Thresholds of the vertebral-pattern check; `enabled=False` measures without abstaining."""
    ranges: RangeCheckConfig = field(default_factory=RangeCheckConfig)
    """Tolerance of the trained-range warnings."""

    def __post_init__(self) -> None:
        check_choice(self.force_convention, "--force-convention")

    def to_dict(self) -> dict[str, Any]:
        return {
            "scoring": self.scoring.to_dict(),
            "reliance": self.reliance,
            "levels": self.levels.to_dict(),
            "force_convention": self.force_convention,
            "signal_check": self.signal_check.to_dict(),
            "ranges": self.ranges.to_dict(),
        }


def _base_positions(session: Session, signals: SessionSignals) -> tuple[FloatArray, FloatArray] | None:
    """Positions along the scan [mm] of every finite pose sample, and those samples [m]."""
    pose = session.pose
    if pose is None:
        return None
    s = position_along_mm(signals.axis, pose, pose.t_ns)
    keep = np.isfinite(s) & np.all(np.isfinite(pose.position_m), axis=1)
    return (s[keep], pose.position_m[keep]) if np.any(keep) else None


def _abstention(weak: list[SignalQuality]) -> str:
    """Why a method whose inputs all failed the signal check abstains."""
    if len(weak) == 1:
        return str(weak[0].reason)
    detail = "; ".join(str(q.reason) for q in weak)
    return f"neither input carries a vertebral pattern, so fusion cannot run: {detail}"


def _level_results(loc: Localisation, where: tuple[FloatArray, FloatArray] | None) -> tuple[LevelResult, ...]:
    out = []
    for name, est in loc.levels.items():
        base: tuple[float, float, float] | None = None
        if where is not None:
            s, xyz = where
            p = xyz[int(np.argmin(np.abs(s - est.centre_mm)))]
            base = (float(p[0]), float(p[1]), float(p[2]))
        out.append(
            LevelResult(
                name,
                est.start_mm,
                est.end_mm,
                est.centre_mm,
                est.confidence,
                est.n_runs,
                base,
                loc.level_reliance(name),
                est.abstained,
            )
        )
    return tuple(out)


def locate_levels(
    session: Session,
    signals: SessionSignals,
    bundle: ModelBundle,
    session_id: str,
    *,
    reliance: bool = True,
    progress: StageProgress | None = None,
    config: LocaliseConfig | None = None,
    quality: dict[str, SignalQuality] | None = None,
    agreement: SignalAgreement | None = None,
) -> dict[Method, MethodResult]:
    """Run every localiser of `bundle` that the signals allow; score against the session's labels.

    `quality`: the signal check of each modality; a method whose every input failed it abstains. Fusion
    with one failed input degrades to its other input: it gives that modality's own localiser's levels
    (`MethodResult.fallback`; a network trained on both inputs is outside its training with one of them
    zeroed, and fell below the remaining modality there). Without that localiser in the bundle, the fusion
    network runs with the failed input entering as a missing one. With one or both failed, fusion reads
    both when `agreement` (acted on) says the two signals agree (`MethodResult.on_agreement`): two patterns
    measured by different physics that line up are evidence that the failed one carries the levels."""
    where = _base_positions(session, signals)
    labelled = session.labels is not None and bool(session.labels.levels)
    failed = {m: q for m, q in (quality or {}).items() if not q.informative}
    agreed = agreement is not None and agreement.acted_on and agreement.agrees and bool(failed)
    hidden: dict[Method, Localisation] = {}  # single localisers that abstained, for a pooling fusion
    config = config or LocaliseConfig()
    design = bundle.design  # its fitted parameters serve every design asked for instead
    if config.fusion_design is not None and config.fusion_design != design.name:
        design = replace(design, name=config.fusion_design)
    methods: dict[Method, MethodResult] = {}
    order: tuple[Method, ...] = ("force", "us", "fusion")  # fusion may pool the other two
    for k, variant in enumerate(order, start=1):
        if progress:
            progress("locating levels", k - 1, len(TRUSTED_FIRST))
        localiser = _localiser_of(bundle, variant, design)
        if localiser is None and not (variant == "fusion" and design.pools):
            what = (
                "early-dropout fusion network" if design.name == "early-dropout" else f"{variant} localiser"
            )
            methods[variant] = MethodResult(variant, reason=f"the model bundle has no {what}")
            continue
        inputs = [CHANNEL_NAMES[c] for c in CHANNELS[variant]]
        reads_both = variant == "fusion" and agreed  # the agreement stands for the inputs that failed
        weak = [] if reads_both else [failed[m] for m in inputs if m in failed]
        removed = frozenset(q.modality for q in weak)
        absent = frozenset(m for m in inputs if getattr(signals, m) is None)
        lost = removed | absent
        if weak and len(lost) == len(inputs):
            # every input failed the check or is missing
            none_found = abstained_scores(session.labels, session_id) if session.labels and labelled else None
            missing = "".join(f"{signals.missing.get(m, f'no {m} signal')}; " for m in sorted(absent))
            methods[variant] = MethodResult(
                variant, reason=missing + _abstention(weak), scores=none_found, abstained=True
            )
            if agreed and design.pools and localiser is not None:
                hidden_seq = signals_sequence(signals, variant, session_id, session.labels)
                if not isinstance(hidden_seq, str):
                    hidden[variant] = localise(localiser, hidden_seq, reliance=False, config=config)
            continue
        if variant == "fusion" and len(lost) == 1 and _single(lost) in bundle.localisers:
            methods["fusion"] = _fallback(methods[_single(lost)], next(iter(lost)), reliance, bool(absent))
            continue
        seq = signals_sequence(signals, variant, session_id, session.labels, removed)
        if isinstance(seq, str):
            methods[variant] = MethodResult(variant, reason=seq)
            continue
        if variant == "fusion" and design.pools:
            locs = hidden | {v: m.localisation for v, m in methods.items() if m.localisation is not None}
            loc_or_reason = _pooled(design, locs, seq, bundle, reliance, config)
            if isinstance(loc_or_reason, str):
                methods[variant] = MethodResult(variant, reason=loc_or_reason)
                continue
            loc = loc_or_reason
        else:
            assert localiser is not None
            loc = localise(localiser, seq, reliance=reliance, config=config)
        scores = raw_scores = None
        if session.labels is not None and labelled:
            declined = [name for name, est in loc.levels.items() if est.abstained]
            scores = score_session(
                loc.classes, seq.positions_mm, session.labels, session=session_id, abstained=declined
            )
            if loc.raw_classes is not None:
                raw_scores = score_session(
                    loc.raw_classes, seq.positions_mm, session.labels, session=session_id
                )
        methods[variant] = MethodResult(
            variant,
            None,
            loc,
            _level_results(loc, where),
            scores,
            raw_scores,
            inputs_removed=tuple(sorted(removed)),
            design=design.name if variant == "fusion" else None,
            on_agreement=reads_both,
        )
    return {v: methods[v] for v in TRUSTED_FIRST if v in methods}


def _localiser_of(bundle: ModelBundle, variant: Method, design: FusionDesign) -> Localiser | None:
    """The network that runs `variant`: for fusion, the one of its design (None for a pooling design)."""
    if variant != "fusion":
        return bundle.localisers.get(variant)
    if design.name == "early-dropout":
        return bundle.design_localiser
    return None if design.pools else bundle.localisers.get("fusion")


def _pooled(
    design: FusionDesign,
    locs: dict[Method, Localisation],
    seq: Sequence1D,
    bundle: ModelBundle,
    reliance: bool,
    config: LocaliseConfig,
) -> Localisation | str:
    """Fusion by a pooling design from the force and US localisations `locs` (or why it cannot run).
    Removing one input leaves the other's posterior: that is the reliance measured."""
    if "force" not in locs or "us" not in locs:
        missing = [v for v in ("force", "us") if v not in locs]
        return f"{design.name} fusion pools the force and US posteriors; {' and '.join(missing)} did not run"
    p_force, p_us = locs["force"].probabilities, locs["us"].probabilities
    reference = bundle.localisers["force"]
    return localisation_of(
        "fusion",
        fuse(design, p_force, p_us, seq.positions_mm),
        seq,
        durations=reference.durations,
        priors=reference.class_priors,
        config=config,
        temperature=1.0,
        ablated={"force": p_us, "us": p_force} if reliance else None,
    )


def _single(removed: frozenset[str]) -> Method:
    """The single-modality variant left when fusion loses the one input in `removed`."""
    return "us" if "force" in removed else "force"


def _fallback(
    single: MethodResult, removed: str, reliance: bool = True, absent: bool = False
) -> MethodResult:
    """Fusion as the single-modality result `single` (its other input, `removed`, failed the signal check,
    or is `absent` from the recording): the same levels and scores; with `reliance`, all of it on the kept
    input (removing it removes every input, so the drop is the chosen class's whole probability)."""
    if single.localisation is None:
        why = "is missing" if absent else "is not informative here"
        return MethodResult(
            "fusion",
            reason=f"{removed} {why} and the {single.variant}-only method did not run ({single.reason})",
            inputs_removed=(removed,),
        )
    loc = single.localisation
    chosen = loc.probabilities[loc.classes, np.arange(loc.classes.size)]
    drops = {single.variant: chosen, removed: np.zeros_like(chosen)} if reliance else None
    fused = replace(loc, variant="fusion", reliance=drops)
    return MethodResult(
        "fusion",
        None,
        fused,
        tuple(lv._replace(reliance=fused.level_reliance(lv.level)) for lv in single.levels),
        single.scores,
        single.raw_scores,
        inputs_removed=(removed,),
        fallback=single.variant,
    )


def _check_warnings(
    quality: dict[str, SignalQuality], enabled: bool, agreement: SignalAgreement | None = None
) -> list[str]:
    out = []
    acted_on = agreement is not None and agreement.acted_on
    agrees = acted_on and agreement is not None and agreement.agrees
    for modality, q in quality.items():
        if q.informative:
            continue
        other = "us" if modality == "force" else "force"
        if not enabled:
            consequence = "the signal check is off, so it is used anyway"
        elif agrees:
            consequence = f"{MODALITY_NAMES[modality]}-only abstains; fusion reads it, as the signals agree"
        elif other in quality and quality[other].informative:
            consequence = (
                f"{MODALITY_NAMES[modality]}-only abstains; fusion uses {MODALITY_NAMES[other]} only"
            )
        else:
            consequence = f"{MODALITY_NAMES[modality]}-only abstains"
        out.append(f"not informative here: {q.reason}; {consequence}")
    if enabled and agreement is not None and out and acted_on:
        if agrees:
            alone = "neither passes" if len(out) == 2 else "one does not pass"
            out.append(f"fusion reads both signals: {alone} alone, but they agree ({agreement.figures()})")
        elif len(out) == 2:
            out.append(f"fusion abstains: {agreement.reason}")
    return out


def default_report_dir(recording: str | Path) -> Path:
    """Where the report of `recording` goes when no folder is given: ``<name>-report`` beside it, the name
    without its last suffix (``scan.mcap`` → ``scan-report``)."""
    path = Path(recording)
    return path.with_name(f"{path.name.rsplit('.', 1)[0]}-report")


def _in_background(fn: Callable[[Path], str], path: Path) -> Future[tuple[str, float]]:
    """`fn(path)` and its wall time [s], run in a thread: hashing a recording (hashlib releases the GIL)
    overlaps frame scoring instead of adding to it. `result()` raises what `fn` raised."""

    def timed() -> tuple[str, float]:
        start = time.perf_counter()
        return fn(path), time.perf_counter() - start

    pool = ThreadPoolExecutor(1, thread_name_prefix="spinefuse-hash")
    future = pool.submit(timed)
    pool.shutdown(wait=False)
    return future


def analyze_session(
    path: str | Path,
    bundle: ModelBundle,
    options: AnalyzeOptions | None = None,
    *,
    open_options: OpenOptions | None = None,
    fmt: str | None = None,
    progress: StageProgress | None = None,
    background_imports: tuple[str, ...] = (),
    designs: tuple[DesignName, ...] = (),
    session: Session | None = None,
) -> Analysis:
    """Analyse one recording with the models of `bundle`. Raises `SpinefuseError` (e.g. `RecordingError`)
    when the recording cannot be read or has no probe pose; a missing force or ultrasound stream only
    stops the methods that need it. `fmt` forces a reader (as `io.open_session`).

    `background_imports` (e.g. `report.FIGURE_MODULES` when a report follows) are imported in a background
    thread (`spinefuse.imports`) from the end of the first batch of frames on: frame scoring spends its
    time in native code that releases the GIL, while opening the recording and the force signal (which
    imports scipy) hold it (queued after the signals when no frame is scored).

    `designs`: fusion designs to run as well, for comparison (`Analysis.designs`).

    `session`: the recording at `path` already open (e.g. kept by the caller to annotate it afterwards,
    `report.annotate`); it is not opened again, and its opening time is the caller's to record
    (`timings_s` has no 'open' then)."""
    options = options or AnalyzeOptions()
    timings: dict[str, float] = {}
    path = Path(path)
    if session is None:
        start = time.perf_counter()
        session = open_session(path, open_options, fmt=fmt)
        timings["open"] = time.perf_counter() - start
    hashing = _in_background(input_sha256, path)

    def on_frames(done: int, total: int) -> None:
        import_in_background(*background_imports)  # queued once; a no-op from the second batch on
        if progress:
            progress("scoring frames", done, total)

    start = time.perf_counter()
    signals = session_signals(
        session,
        bundle.frame_model,
        bundle.settings,
        scoring=options.scoring,
        progress=on_frames,
        force_convention=options.force_convention,
    )
    timings["signals"] = time.perf_counter() - start
    import_in_background(*background_imports)
    timings.update({f"signals.{k}": v for k, v in signals.timings_s.items()})
    digest, timings["hash"] = hashing.result()
    session_id = str(session.metadata.get("session_id") or path.stem)
    start = time.perf_counter()
    quality = check_signals(signals, options.signal_check)
    agreement = signals_agreement(signals, options.signal_check)
    acting = options.signal_check.enabled
    methods = locate_levels(
        session,
        signals,
        bundle,
        session_id,
        reliance=options.reliance,
        progress=progress,
        config=options.levels,
        quality=quality if acting else None,
        agreement=agreement if acting else None,
    )
    timings["localise"] = time.perf_counter() - start
    compared = {
        name: locate_levels(
            session,
            signals,
            bundle,
            session_id,
            reliance=False,
            config=replace(options.levels, fusion_design=name),
            quality=quality if acting else None,
            agreement=agreement if acting else None,
        )["fusion"]
        for name in designs
    }
    if not any(m.ran or m.abstained for m in methods.values()):
        reasons = "; ".join(f"{m.name}: {m.reason}" for m in methods.values())
        raise SignalError(f"{path}: no method could run ({reasons})")
    warnings = [
        *(signals.force.warnings if signals.force else []),
        *(signals.us.warnings if signals.us else []),
        *_check_warnings(quality, acting, agreement),
    ]
    period = dominant_period(quality)
    scan = scan_figures(session, signals, *(period if period else (None, "")))
    warnings += range_warnings(scan, bundle.trained_ranges, options.ranges)
    simulated = bool(session.metadata.get("simulated", False))
    if bundle.trained_on_simulated and not simulated:
        warnings.append(
            f"the models were trained on {SIMULATED} sessions only; this recording is not simulated"
        )
    return Analysis(
        source=path,
        input_sha256=digest,
        session=session.summary(),
        simulated=simulated,
        labels=session.labels if session.labels and session.labels.levels else None,
        signals=signals,
        methods=methods,
        models=bundle.describe(),
        options=options.to_dict() | {"signals": bundle.settings.to_dict()},
        timings_s=timings,
        software=software_versions(),
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        warnings=tuple(warnings),
        signal_quality=quality,
        signal_agreement=agreement,
        scan=scan,
        trained_ranges=bundle.trained_ranges,
        designs=compared,
    )

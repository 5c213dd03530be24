"""Scan, find a level, go there: the paper's facet application on the robot.

`capture_at_level` records the transverse scan (`run_capture`), analyses it with a model bundle
(`spinefuse.analyze`), takes the chosen level from the fusion prediction (or, if fusion could not run, the
single modality that did, named in the result), moves to where the probe passed the level's centre, turns
by `paramedian_rotation_deg` and records the paramedian-sagittal sweep (`sweep_at`) into a second file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import SignalError
from ..progress import DistanceProgress, StageDistanceProgress
from .backend import RobotBackend
from .capture import as_driver, capture_metadata, open_recorder, run_capture, sweep_at
from .driver import RobotDriver
from .protocol import CaptureProtocol
from .safety import SafetyLimits


@dataclass(frozen=True)
class TargetResult:
    """The two recordings, the analysis of the scan, and the level the robot went to."""

    scan_path: Path
    sweep_path: Path
    level: str
    method: str
    centre_mm: float
    confidence: float
    position_base_m: tuple[float, float, float]
    report_dir: Path | None = None


def capture_at_level(
    backend: RobotBackend | RobotDriver,
    protocol: CaptureProtocol,
    limits: SafetyLimits | None,
    scan_path: str | Path,
    sweep_path: str | Path,
    bundle_dir: str | Path,
    level: str,
    *,
    report_dir: str | Path | None = None,
    subject_id: str | None = None,
    progress: StageDistanceProgress | None = None,
) -> TargetResult:
    """Scan, locate `level` (e.g. 'L3') with the bundle's models, sweep there. Raises `SignalError` when no
    method found the level (the robot does not move to a guess; an abstained level is not found); the scan
    file is kept in that case."""
    from ..analyze import analyze_session
    from ..fusion.bundle import load_bundle
    from ..results import by_trust

    bundle = load_bundle(bundle_dir)  # before the robot moves: a missing bundle stops nothing mid-way
    driver = as_driver(backend, limits)

    def stage(name: str) -> DistanceProgress:
        return lambda done, total: progress(name, done, total) if progress else None

    scan = run_capture(driver, protocol, limits, scan_path, subject_id=subject_id, progress=stage("scanning"))
    from ..report.figure import FIGURE_MODULES

    analysis = analyze_session(scan, bundle, background_imports=FIGURE_MODULES if report_dir else ())
    if report_dir is not None:
        from ..report import write_report

        write_report(analysis, report_dir)
    chosen = None
    for method in by_trust(analysis.methods):
        found = {lv.level: lv for lv in method.levels}
        if level in found and found[level].base_position_m is not None and not found[level].abstained:
            chosen = (method.name, found[level])
            break
    if chosen is None:
        ran = [m.name for m in analysis.methods.values() if m.ran]
        raise SignalError(
            f"{scan}: {level} was not found by {', '.join(ran) or 'any method'}; no sweep was recorded"
        )
    name, target = chosen
    assert target.base_position_m is not None
    info = driver.backend.info
    metadata = capture_metadata(
        info,
        protocol,
        driver.limits,
        kind="sweep",
        subject_id=subject_id,
        recorded_ns=driver.now_ns(),
        extra={"target": {"level": level, "method": name, "centre_mm": target.centre_mm, "scan": scan.name}},
    )
    recorder = open_recorder(driver, sweep_path, metadata)
    try:
        sweep_at(driver, target.base_position_m, protocol, limits, recorder, progress=stage("sweeping"))
        sweep = recorder.close()
    except BaseException:
        recorder.abort()
        raise
    return TargetResult(
        scan,
        sweep,
        level,
        name,
        target.centre_mm,
        target.confidence,
        target.base_position_m,
        Path(report_dir) if report_dir is not None else None,
    )

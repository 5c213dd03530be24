"""Scan until a level is found, stop over it, sweep there: the paper's facet application on the robot.

`capture_at_level` records the transverse scan (`run_capture`) with a `robot.online.TargetWatcher`: the
streaming localiser runs on the scan as it is recorded, with the bundle's models (fusion as the bundle's
design says, else the single modality that can run, named in the result), and the scan ends once the
target level is committed (a level is committed only once the probe has passed its end). The probe then
slides back on the skin, under force control, to where it passed the level's committed centre, so that it
stops over it; there it lifts, turns by `paramedian_rotation_deg` and records the paramedian-sagittal
sweep (`sweep_at`) into a second file. A target not committed during the scan but found by the whole
scan's decode at its end (`robot.online`: 'found after the scan') is stopped over the same way. A target
the scan never reaches (found by neither, or lying before where the scan started) ends the scan with that
reason (`SignalError`, the scan file kept
with the reason in its metadata, `extra.online`). With the simulator's truth the result gives the labelled
centre of the level, so the stop can be scored (SIMULATED).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SignalError
from ..fusion.streaming import CommittedLevel
from ..progress import DistanceProgress, StageDistanceProgress
from ..replay import ReplayOptions
from .backend import RobotBackend
from .capture import as_driver, capture_metadata, open_recorder, retract, run_capture, scan_line, sweep_at
from .driver import RobotDriver
from .online import Outcome, TargetWatcher
from .protocol import CaptureProtocol
from .safety import SafetyLimits

CENTRE_TOLERANCE_MM = 0.5
"""A stop closer than this to the committed centre [mm] needs no slide back."""


@dataclass(frozen=True)
class TargetResult:
    """The two recordings, the level the robot stopped over (as committed online, or found by the whole
    scan's decode at its end: `outcome`) and where it stopped."""

    scan_path: Path
    sweep_path: Path
    level: str
    method: str
    centre_mm: float
    """The level's centre along the scan [mm] (from the first recorded pose), as committed."""
    confidence: float
    position_base_m: tuple[float, float, float]
    """Where the probe passed that centre [m, base frame]: where it stopped and swept."""
    report_dir: Path | None = None
    stopped_mm: float = float("nan")
    """Where the probe stopped over the level, along the scan [mm]."""
    labelled_centre_mm: float | None = None
    """The level's labelled centre along the scan [mm] (the simulator's truth; None without labels)."""
    committed: tuple[CommittedLevel, ...] = ()
    """Every level committed when the scan ended."""
    scan_end_mm: float = float("nan")
    """How far along the scan the probe went before it slid back [mm]."""
    outcome: Outcome = "found"
    """'found' (committed during the scan) or 'found after the scan' (`robot.online`)."""

    @property
    def stop_error_mm(self) -> float | None:
        """Stop position minus the labelled centre [mm] (None without labels)."""
        if self.labelled_centre_mm is None:
            return None
        return self.stopped_mm - self.labelled_centre_mm


def _along_mm(watcher: TargetWatcher, protocol: CaptureProtocol, position_m: np.ndarray) -> float:
    """`position_m` along the scan direction from the first recorded pose [mm]."""
    pose = watcher.live.session().pose
    assert pose is not None
    return float((np.asarray(position_m) - pose.position_m[0]) @ protocol.direction) * 1e3


def _labelled_centre(scan: Path, level: str) -> float | None:
    from ..io import open_session

    labels = open_session(scan).labels
    for seg in labels.levels if labels is not None else ():
        if seg.level == level and seg.start_mm is not None and seg.end_mm is not None:
            return (float(seg.start_mm) + float(seg.end_mm)) / 2.0
    return None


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
    options: ReplayOptions | None = None,
    sweep: bool = True,
) -> TargetResult:
    """Scan until `level` (e.g. 'L3') is committed online, stop over its centre, sweep there (module
    docstring). `options`: the online pipeline's settings (update interval, streaming thresholds);
    without `sweep` the robot stops over the level and lifts off. Raises `SignalError` when the scan did
    not reach the level (found neither during the scan nor by the whole scan's decode at its end: the robot
    does not move to a guess); the scan file is kept in that case. With
    `report_dir`, the scan's offline analysis is written there after the sweep."""
    from ..fusion.bundle import load_bundle

    bundle = load_bundle(bundle_dir)  # before the robot moves: a missing bundle stops nothing mid-way
    driver = as_driver(backend, limits)
    info = driver.backend.info

    def stage(name: str) -> DistanceProgress:
        return lambda done, total: progress(name, done, total) if progress else None

    metadata = capture_metadata(info, protocol, driver.limits, kind="scan", subject_id=subject_id)
    watcher = TargetWatcher(bundle, level, metadata, options, source=Path(scan_path))
    scan = run_capture(
        driver,
        protocol,
        limits,
        scan_path,
        subject_id=subject_id,
        progress=stage("scanning"),
        watcher=watcher,
        lift_off=False,
    )
    found = watcher.found
    if found is None:
        retract(driver, protocol)
        raise SignalError(f"{scan}: {watcher.reason}; no sweep was recorded")
    centre = watcher.base_position_m(found.centre_mm)
    end_mm = _along_mm(watcher, protocol, driver.state().position_m)
    back_mm = float((driver.state().position_m - centre) @ protocol.direction) * 1e3
    if abs(back_mm) > CENTRE_TOLERANCE_MM:
        towards = -protocol.direction if back_mm > 0 else protocol.direction
        scan_line(
            driver,
            towards,
            abs(back_mm),
            protocol.speed_mm_s,
            protocol.force_setpoint_n,
            protocol.accel_mm_s2,
            protocol,
        )
    stopped_mm = _along_mm(watcher, protocol, driver.state().position_m)
    method = watcher.updates[-1].method or "none"
    base = (float(centre[0]), float(centre[1]), float(centre[2]))
    sweep_file = Path(sweep_path)
    if sweep:
        sweep_metadata = capture_metadata(
            info,
            protocol,
            driver.limits,
            kind="sweep",
            subject_id=subject_id,
            recorded_ns=driver.now_ns(),
            extra={
                "target": {
                    "level": level,
                    "method": method,
                    "centre_mm": found.centre_mm,
                    "scan": scan.name,
                    "outcome": watcher.outcome,
                }
            },
        )
        recorder = open_recorder(driver, sweep_path, sweep_metadata)
        try:
            sweep_at(driver, centre, protocol, limits, recorder, progress=stage("sweeping"))
            sweep_file = recorder.close()
        except BaseException:
            recorder.abort()
            raise
    else:
        retract(driver, protocol)
    if report_dir is not None:
        from ..analyze import analyze_session
        from ..report import write_report
        from ..report.figure import FIGURE_MODULES

        write_report(analyze_session(scan, bundle, background_imports=FIGURE_MODULES), report_dir)
    return TargetResult(
        scan,
        sweep_file,
        level,
        method,
        found.centre_mm,
        found.confidence,
        base,
        Path(report_dir) if report_dir is not None else None,
        stopped_mm,
        _labelled_centre(scan, level),
        tuple(watcher.updates[-1].committed),
        end_mm,
        watcher.outcome,
    )

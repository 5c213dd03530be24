"""Capture a session: approach, scan at the set point and speed, stop, write; and the paramedian sweep.

Phases (each a function over a `RobotDriver`, so that a capture is a sequence of them):

1. `approach`: lift if in contact, move through the air above the target, turn the probe if asked,
   descend to the skin and preload to the set point (not recorded);
2. `scan_line`: recorded: settle at the set point (`settle_s`), a trapezoidal speed profile along the line
   (acceleration, constant speed, deceleration to the exact length), hold (`hold_end_s`); the force along
   the probe axis is held by an admittance loop on the twist's probe-axis component;
3. `retract`: lift off (not recorded).

`run_capture` = approach to the protocol's start + `scan_line` along the spine + retract, written to one MCAP.
A `LineWatcher` given to `scan_line` (`run_capture`) sees every sample and frame of the line as it arrives
and may end the line early (`robot.online`: stop once a target level is found); the probe then
decelerates at the protocol's acceleration and holds.
`sweep_at` = the second phase of the paper's facet application: move to a position along the scan, turn the
probe by `paramedian_rotation_deg` about its axis, sweep across the back, recorded into a given recorder.
The driver checks every command and sample against the safety limits throughout; any failure stops the
robot and leaves no output file.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from .. import __version__
from ..arrays import FloatArray
from ..errors import ConfigError, SafetyStop
from ..progress import DistanceProgress
from ..protocol import other_side
from .backend import BackendInfo, RobotBackend, TruthSource
from .driver import RobotDriver
from .protocol import UP, CaptureProtocol
from .recorder import Recorder
from .safety import SafetyLimits
from .watcher import LineWatcher, Tee

POSITION_GAIN_1_S = 4.0
"""Proportional gain of moves through the air [1/s] (m/s per m of error)."""
CROSS_TRACK_GAIN_1_S = 2.0
"""Gain pulling the probe back onto the scan line [1/s]."""
TURN_GAIN_1_S = 3.0
TURN_TOLERANCE_DEG = 0.1
PRELOAD_TOLERANCE = 0.05
"""Preload is done when the force stays within this fraction of the set point for `PRELOAD_HOLD_S`."""
PRELOAD_HOLD_S = 0.2


class LineResult(NamedTuple):
    """What a recorded line (scan or sweep) did: its span in time, where it went, force and speed held."""

    start_ns: int
    end_ns: int
    start_position_m: FloatArray
    end_position_m: FloatArray
    direction: FloatArray
    travelled_mm: float
    force_mean_n: float
    force_std_n: float
    cruise_speed_mm_s: float
    stopped_early: bool = False
    """A `LineWatcher` ended the line before its length."""


def as_driver(robot: RobotBackend | RobotDriver, limits: SafetyLimits | None = None) -> RobotDriver:
    """`robot` behind the safety monitor: a driver is used as it is, a backend gets a new driver."""
    if isinstance(robot, RobotDriver):
        if limits is not None and limits != robot.limits:
            raise ConfigError("this driver already enforces other safety limits than the ones given")
        return robot
    return RobotDriver(robot, limits)


def _rotation(orientation_xyzw: FloatArray) -> FloatArray:
    return np.asarray(Rotation.from_quat(orientation_xyzw).as_matrix(), dtype=np.float64)


def transverse_orientation(direction: FloatArray) -> FloatArray:
    """The probe pointing down with its y axis along `direction` (the transverse scan pose)."""
    y = np.asarray(direction, dtype=np.float64) - UP * float(np.asarray(direction) @ UP)
    y = y / np.linalg.norm(y)
    z = -UP
    return np.column_stack([np.cross(y, z), y, z])


def turned_about_probe_z(orientation: FloatArray, angle_deg: float) -> FloatArray:
    """`orientation` (probe frame in the base) turned by `angle_deg` about its own z axis."""
    return np.asarray(orientation @ Rotation.from_rotvec([0.0, 0.0, math.radians(angle_deg)]).as_matrix())


# ---------------------------------------------------------------------- motion primitives
def _force_twist(driver: RobotDriver, setpoint_n: float, protocol: CaptureProtocol) -> FloatArray:
    """The probe-axis velocity [m/s, base frame] of the admittance loop: press when below the set point."""
    state = driver.state()
    axis = _rotation(state.orientation_xyzw)[:, 2]
    cap = protocol.approach_speed_mm_s
    speed_mm_s = min(cap, max(-cap, protocol.force_gain_mm_s_n * (setpoint_n - state.contact_force_n)))
    return np.asarray(axis * speed_mm_s * 1e-3)


def move_to(
    driver: RobotDriver,
    target_m: npt.ArrayLike,
    speed_mm_s: float,
    protocol: CaptureProtocol,
    *,
    tolerance_mm: float = 0.3,
) -> None:
    """Move the probe to `target_m` (refused outside the workspace) at up to `speed_mm_s`, then stop."""
    target = np.asarray(target_m, dtype=np.float64)
    driver.check_target(target)
    dt = 1.0 / protocol.control_rate_hz
    distance_mm = float(np.linalg.norm(target - driver.state().position_m)) * 1e3
    deadline = 3.0 * distance_mm / speed_mm_s + 2.0
    elapsed = 0.0
    while True:
        error = target - driver.state().position_m
        dist_mm = float(np.linalg.norm(error)) * 1e3
        if dist_mm <= tolerance_mm:
            break
        if elapsed > deadline:
            raise _timeout(
                driver, f"the probe did not reach {target.round(4).tolist()} m in {deadline:.1f} s"
            )
        v_mm_s = min(speed_mm_s, POSITION_GAIN_1_S * dist_mm)
        driver.command_twist(error / np.linalg.norm(error) * v_mm_s * 1e-3)
        driver.wait(dt)
        elapsed += dt
    driver.stop()


def turn_to(driver: RobotDriver, orientation: FloatArray, protocol: CaptureProtocol) -> None:
    """Turn the probe in place to `orientation` (a rotation matrix, probe frame in the base)."""
    dt = 1.0 / protocol.control_rate_hz
    target = Rotation.from_matrix(orientation)
    first = (target * Rotation.from_quat(driver.state().orientation_xyzw).inv()).magnitude()
    deadline = 3.0 * math.degrees(first) / protocol.turn_rate_deg_s + 2.0
    elapsed = 0.0
    while True:
        error = (target * Rotation.from_quat(driver.state().orientation_xyzw).inv()).as_rotvec()
        angle = float(np.linalg.norm(error))
        if math.degrees(angle) < TURN_TOLERANCE_DEG:
            break
        if elapsed > deadline:
            raise _timeout(driver, f"the probe did not turn within {deadline:.1f} s")
        rate = min(math.radians(protocol.turn_rate_deg_s), TURN_GAIN_1_S * angle)
        driver.command_twist(np.zeros(3), error / angle * rate)
        driver.wait(dt)
        elapsed += dt
    driver.stop()


def make_contact(driver: RobotDriver, setpoint_n: float, protocol: CaptureProtocol) -> None:
    """Descend along the probe axis to the skin, then preload to the set point (not recorded)."""
    dt = 1.0 / protocol.control_rate_hz
    start = driver.state().position_m.copy()
    axis = _rotation(driver.state().orientation_xyzw)[:, 2]
    while driver.state().contact_force_n < protocol.contact_threshold_n:
        descended_mm = float((driver.state().position_m - start) @ axis) * 1e3
        if descended_mm > protocol.max_descent_mm:
            driver.stop()
            raise SafetyStop(
                "contact",
                f"no contact after descending {descended_mm:.0f} mm (limit {protocol.max_descent_mm:g} mm)",
                descended_mm=descended_mm,
            )
        driver.command_twist(axis * protocol.approach_speed_mm_s * 1e-3)
        driver.wait(dt)
    settled = elapsed = 0.0
    while settled < PRELOAD_HOLD_S:
        if elapsed > 5.0:
            raise _timeout(driver, f"the contact force did not settle at {setpoint_n:g} N within 5 s")
        driver.command_twist(_force_twist(driver, setpoint_n, protocol))
        driver.wait(dt)
        elapsed += dt
        near = abs(driver.state().contact_force_n - setpoint_n) <= PRELOAD_TOLERANCE * setpoint_n + 0.2
        settled = settled + dt if near else 0.0


def approach(
    driver: RobotDriver,
    target_m: npt.ArrayLike,
    setpoint_n: float,
    protocol: CaptureProtocol,
    *,
    orientation: FloatArray | None = None,
) -> None:
    """From wherever the probe is: lift (off the skin if in contact), move above `target_m` through the
    air, turn to `orientation` if given, go down to `target_m`, descend to the skin, preload to the set point.
    """
    target = np.asarray(target_m, dtype=np.float64)
    driver.check_target(target)
    state = driver.state()
    here = state.position_m
    lift_z = max(float(here[2]), float(target[2]))
    if state.contact_force_n > protocol.contact_threshold_n:
        lift_z = max(lift_z, float(here[2]) + protocol.retract_mm * 1e-3)
    speed = protocol.approach_speed_mm_s
    if lift_z > here[2] + 1e-4:
        move_to(driver, [here[0], here[1], lift_z], speed, protocol)
    move_to(driver, [target[0], target[1], lift_z], speed, protocol)
    if orientation is not None:
        turn_to(driver, orientation, protocol)
    if lift_z > target[2] + 1e-4:
        move_to(driver, target, speed, protocol)
    make_contact(driver, setpoint_n, protocol)


def retract(driver: RobotDriver, protocol: CaptureProtocol) -> None:
    """Lift the probe `retract_mm` straight up."""
    if protocol.retract_mm > 0:
        here = driver.state().position_m
        move_to(driver, here + UP * protocol.retract_mm * 1e-3, protocol.approach_speed_mm_s, protocol)
    driver.stop()


def scan_line(
    driver: RobotDriver,
    direction: npt.ArrayLike,
    length_mm: float,
    speed_mm_s: float,
    setpoint_n: float,
    accel_mm_s2: float,
    protocol: CaptureProtocol,
    *,
    recorder: Recorder | None = None,
    progress: DistanceProgress | None = None,
    watcher: LineWatcher | None = None,
) -> LineResult:
    """The recorded part: settle at the set point, move `length_mm` along `direction` (horizontal) with a
    trapezoidal profile under force control, hold; the recorder writes from the settle to the hold's end.
    `watcher` (with a recorder) sees what is recorded and may end the motion early: the probe then
    decelerates at `accel_mm_s2` to a stop and holds."""
    d = np.asarray(direction, dtype=np.float64)
    d = d - UP * float(d @ UP)
    d = d / np.linalg.norm(d)
    dt = 1.0 / protocol.control_rate_hz
    if recorder is not None:
        driver.sink = recorder if watcher is None else Tee(recorder, watcher)
        recorder.start()
    start_state = driver.state()
    origin = start_state.position_m.copy()
    start_ns = driver.now_ns()

    def hold(duration_s: float) -> None:
        elapsed = 0.0
        while elapsed < duration_s - 1e-9:
            driver.command_twist(_force_twist(driver, setpoint_n, protocol))
            driver.wait(dt)
            elapsed += dt

    hold(protocol.settle_s)
    forces: list[float] = []
    cruise_t: list[float] = []
    cruise_s: list[float] = []
    deadline = 2.0 * length_mm / speed_mm_s + 10.0
    elapsed = 0.0
    stopping: float | None = None  # the speed [mm/s] being ramped down once the watcher ended the line
    while True:
        state = driver.state()
        offset = state.position_m - origin
        done_mm = float(offset @ d) * 1e3
        remaining = length_mm - done_mm
        if progress is not None:
            progress(min(max(done_mm, 0.0), length_mm), length_mm)
        if remaining <= 0.1:
            break
        if elapsed > deadline:
            raise _timeout(driver, f"the scan did not cover {length_mm:g} mm within {deadline:.0f} s")
        ramp = accel_mm_s2 * (elapsed + dt)
        v = min(speed_mm_s, ramp, math.sqrt(2.0 * accel_mm_s2 * remaining))
        v = max(v, min(1.0, speed_mm_s))  # never stall just short of the end
        if stopping is None and watcher is not None and watcher.should_stop():
            stopping = min(v, float(np.linalg.norm(state.velocity_m_s)) * 1e3)
        if stopping is not None:
            stopping = max(stopping - accel_mm_s2 * dt, 0.0)
            v = stopping
            if v <= 0.0:
                break
        elif ramp >= speed_mm_s and math.sqrt(2.0 * accel_mm_s2 * remaining) >= speed_mm_s:
            forces.append(state.contact_force_n)
            cruise_t.append(elapsed)
            cruise_s.append(done_mm)
        cross = offset - d * float(offset @ d)
        cross = cross - UP * float(cross @ UP)
        linear = d * v * 1e-3 - CROSS_TRACK_GAIN_1_S * cross + _force_twist(driver, setpoint_n, protocol)
        driver.command_twist(linear)
        driver.wait(dt)
        elapsed += dt
    hold(protocol.hold_end_s)
    if recorder is not None:
        recorder.pause()
    end = driver.state().position_m.copy()
    speed = float(np.polyfit(cruise_t, cruise_s, 1)[0]) if len(cruise_t) >= 10 else float("nan")
    return LineResult(
        start_ns=start_ns,
        end_ns=driver.now_ns(),
        start_position_m=origin,
        end_position_m=end,
        direction=d,
        travelled_mm=float((end - origin) @ d) * 1e3,
        force_mean_n=float(np.mean(forces)) if forces else float("nan"),
        force_std_n=float(np.std(forces)) if forces else float("nan"),
        cruise_speed_mm_s=speed,
        stopped_early=stopping is not None,
    )


def _timeout(driver: RobotDriver, message: str) -> SafetyStop:
    driver.stop()
    return SafetyStop("timeout", message)


# ---------------------------------------------------------------------- metadata
def capture_metadata(
    info: BackendInfo,
    protocol: CaptureProtocol,
    limits: SafetyLimits,
    *,
    kind: str = "scan",
    subject_id: str | None = None,
    session_id: str | None = None,
    recorded_ns: int | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The session metadata (data_schema) of a capture; `kind` is 'scan' or 'sweep'."""
    if kind not in ("scan", "sweep"):
        raise ConfigError(f"capture kind must be 'scan' or 'sweep', not {kind!r}")
    subject = info.subject or {}
    sid = subject_id or subject.get("subject_id") or "unknown"
    bmi = protocol.bmi if protocol.bmi is not None else subject.get("bmi")
    if kind == "scan":
        setpoint, speed = protocol.force_setpoint_n, protocol.speed_mm_s
        probe = dict(info.probe)
        direction = "cranial"
    else:
        setpoint, speed = protocol.sweep_setpoint_n, protocol.sweep_speed_mm_s
        probe = dict(info.sweep_probe or {**info.probe, "orientation": "paramedian-sagittal"})
        first = protocol.sweep_first_side
        direction = f"{first} to {other_side(first)} (lateral, paramedian-sagittal sweep)"
    speed = min(speed, limits.max_speed_mm_s)  # what the driver lets through
    doc: dict[str, Any] = {
        "schema_version": 1,
        "subject_id": str(sid),
        "session_id": session_id or f"{sid}-capture-{kind}-{setpoint:g}N-{speed:g}mms",
        "force_setpoint_n": setpoint,
        "speed_mm_s": speed,
        "scan_direction": direction,
        **({"sweep_first_side": protocol.sweep_first_side} if kind == "sweep" else {}),
        "robot": {"model": info.robot_model, "controller": info.controller},
        "sensor": {"model": info.sensor_model, "frame_id": info.sensor_frame_id},
        "simulated": info.simulated,
    }
    if probe:
        doc["probe"] = probe
    if bmi is not None:
        doc["bmi"] = float(bmi)
    if subject.get("sex") in ("female", "male", "other", "unknown"):
        doc["sex"] = subject["sex"]
    if recorded_ns is not None:
        doc["recorded_at"] = datetime.fromtimestamp(recorded_ns / 1e9, UTC).isoformat(timespec="milliseconds")
    if info.simulated:
        if info.simulator:
            doc["simulator"] = dict(info.simulator)
        doc["operator_notes"] = (
            "Simulated capture: spinefuse.robot drove a simulated robot over a spinefuse.sim subject."
        )
    doc["extra"] = {
        "capture": {
            "kind": kind,
            "backend": info.name,
            "spinefuse_version": __version__,
            "protocol": protocol.describe(),
            "safety_limits": limits.describe(),
        },
        **({"subject": subject["extra"]} if subject.get("extra") else {}),
        **(extra or {}),
    }
    return doc


def _measured(line: LineResult, driver: RobotDriver) -> dict[str, Any]:
    def num(x: float) -> float | None:
        return round(x, 4) if math.isfinite(x) else None

    return {
        "travelled_mm": num(line.travelled_mm),
        "force_mean_n": num(line.force_mean_n),
        "force_std_n": num(line.force_std_n),
        "cruise_speed_mm_s": num(line.cruise_speed_mm_s),
        "max_force_n": num(driver.monitor.max_force_seen_n),
        "clamped_commands": driver.monitor.clamped_commands,
        "duration_s": round((line.end_ns - line.start_ns) / 1e9, 3),
        "stopped_early": line.stopped_early,
    }


def open_recorder(driver: RobotDriver, path: str | Path, metadata: dict[str, Any]) -> Recorder:
    """A recorder into `path` in the backend's frames, expecting labels when the backend knows the truth."""
    info = driver.backend.info
    return Recorder(
        path,
        metadata,
        expect_labels=isinstance(driver.backend, TruthSource),
        base_frame_id=info.base_frame_id,
        sensor_frame_id=info.sensor_frame_id,
    )


# ---------------------------------------------------------------------- the two phases
def run_capture(
    backend: RobotBackend | RobotDriver,
    protocol: CaptureProtocol,
    limits: SafetyLimits | None,
    out_path: str | Path,
    *,
    subject_id: str | None = None,
    session_id: str | None = None,
    extra_metadata: dict[str, Any] | None = None,
    progress: DistanceProgress | None = None,
    watcher: LineWatcher | None = None,
    lift_off: bool = True,
) -> Path:
    """Approach the start, scan at the set point and speed, stop, lift off, write `out_path` (MCAP).

    `watcher` sees the scan as it is recorded and may end it early (`scan_line`); what it found goes into
    the metadata (`extra.online`). Without `lift_off` the probe stays on the skin where the scan ended.

    The whole plan (start, end, lift-off) is checked against the workspace before anything moves; the set
    point must be below the force limit. The file appears only when the capture completed (temporary name,
    then rename); on any failure the robot is stopped, nothing is left, and the error is raised
    (`SafetyStop` for a safety stop).
    """
    driver = as_driver(backend, limits)
    limits = driver.limits
    if protocol.force_setpoint_n >= limits.max_force_n:
        raise ConfigError(
            f"the force set point {protocol.force_setpoint_n:g} N is not below the force limit "
            f"{limits.max_force_n:g} N"
        )
    end = protocol.end_position_m
    for what, point in (
        ("scan start", protocol.start),
        ("scan end", end),
        ("lift-off point", end + UP * protocol.retract_mm * 1e-3),
    ):
        driver.check_target(point, what)
    info = driver.backend.info
    truth = driver.backend if isinstance(driver.backend, TruthSource) else None
    recorder: Recorder | None = None
    try:
        approach(
            driver,
            protocol.start,
            protocol.force_setpoint_n,
            protocol,
            orientation=transverse_orientation(protocol.direction),
        )
        metadata = capture_metadata(
            info,
            protocol,
            limits,
            kind="scan",
            subject_id=subject_id,
            session_id=session_id,
            recorded_ns=driver.now_ns(),
            extra=extra_metadata,
        )
        recorder = open_recorder(driver, out_path, metadata)
        line = scan_line(
            driver,
            protocol.direction,
            protocol.length_mm,
            protocol.speed_mm_s,
            protocol.force_setpoint_n,
            protocol.accel_mm_s2,
            protocol,
            recorder=recorder,
            progress=progress,
            watcher=watcher,
        )
        _finish_labels(recorder, truth, line)
        if watcher is not None:
            watcher.finish()
            recorder.update_extra(online=watcher.describe())
        if lift_off:
            retract(driver, protocol)
        recorder.update_extra(measured=_measured(line, driver))
        return recorder.close()
    except BaseException:
        driver.halt()
        if recorder is not None:
            recorder.abort()
        raise
    finally:
        driver.sink = None


def _finish_labels(recorder: Recorder, truth: TruthSource | None, line: LineResult) -> None:
    if truth is None or not recorder.expects_labels:
        return
    first = recorder.first_position_m
    if first is None or recorder.start_ns is None or recorder.end_ns is None:
        return
    labels = truth.truth_labels(recorder.start_ns, recorder.end_ns, first, line.direction)
    if labels is not None:
        recorder.set_labels(labels)


def sweep_direction(protocol: CaptureProtocol) -> FloatArray:
    """The direction of travel of the paramedian sweep [unit vector, base frame]: across the back, from the
    subject's `sweep_first_side` to the other side (`CaptureProtocol.sweep_direction`). The probe's turn
    (`paramedian_rotation_deg`) sets the imaging plane only, not which way the sweep goes."""
    return protocol.sweep_direction


def sweep_at(
    backend: RobotBackend | RobotDriver,
    position_base_m: npt.ArrayLike,
    protocol: CaptureProtocol,
    limits: SafetyLimits | None,
    recorder: Recorder,
    *,
    progress: DistanceProgress | None = None,
) -> LineResult:
    """The facet phase: at `position_base_m` (a point along the scan, on or above the skin), lift, turn the
    probe by `paramedian_rotation_deg` about its axis, sweep `±sweep_half_width_mm` across the back from the
    subject's `sweep_first_side` to the other side (`sweep_direction`) at `sweep_speed_mm_s` under
    `sweep_setpoint_n` (the simulator's Dataset 3 protocol), lift off.

    Records into `recorder` (settle, sweep, hold) and gives it the truth labels when the backend has them;
    the caller closes the recorder (`capture_metadata(kind="sweep")` builds its metadata).
    """
    driver = as_driver(backend, limits)
    centre = np.asarray(position_base_m, dtype=np.float64).reshape(3)
    d = sweep_direction(protocol)
    half = protocol.sweep_half_width_mm * 1e-3
    air = centre + UP * protocol.retract_mm * 1e-3
    start, end = air - d * half, air + d * half
    for what, point in (("sweep start", start), ("sweep end", end), ("sweep centre", centre)):
        driver.check_target(point, what)
    orientation = turned_about_probe_z(
        transverse_orientation(protocol.direction), protocol.paramedian_rotation_deg
    )
    truth = driver.backend if isinstance(driver.backend, TruthSource) else None
    try:
        approach(driver, start, protocol.sweep_setpoint_n, protocol, orientation=orientation)
        line = scan_line(
            driver,
            d,
            2.0 * protocol.sweep_half_width_mm,
            protocol.sweep_speed_mm_s,
            protocol.sweep_setpoint_n,
            protocol.sweep_accel_mm_s2,
            protocol,
            recorder=recorder,
            progress=progress,
        )
        _finish_labels(recorder, truth, line)
        retract(driver, protocol)
        recorder.update_extra(measured=_measured(line, driver))
        return line
    except BaseException:
        driver.halt()
        raise
    finally:
        driver.sink = None

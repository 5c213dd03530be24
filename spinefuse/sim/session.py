"""One simulated robotic scan, from subject to an MCAP file that follows data_schema.

Streams: pose at 100 Hz and F/T at 500 Hz on the robot clock; frames at 30 fps on the frame grabber's
clock (which may be offset and skewed, a corruption). Header stamps carry per-sample jitter; log times add a
transport latency of 1–1.6 ms. Labels are the true level extents from the anatomy: along the scan in mm
(arc length from the first pose sample) and in time [ns] on the robot clock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .. import __version__
from ..arrays import FloatArray, Int64Array
from ..config import Config
from ..errors import InputError
from ..io.writer import SessionWriter
from ..progress import CountProgress
from .anatomy import Subject, cross_section
from .bmode_config import BModeConfig
from .corruptions import CorruptionRates, SessionCorruptions, draw_corruptions
from .display import DisplayConfig, FrameGrabber
from .dynamics import ContactModel, ScanProtocol, ScanState, simulate_scan

EPOCH_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z, the start of simulated time
SIM_ROBOT_MODEL = "simulated (KUKA LBR iiwa 7 R800 protocol)"
"""The robot model the simulator (and the simulated capture backend) records."""
SIM_SENSOR_MODEL = "simulated 6-axis F/T"
"""The force/torque sensor model the simulator (and the simulated capture backend) records."""


def transverse_probe(bmode: BModeConfig | None = None) -> dict[str, Any]:
    """Metadata of the simulated transverse probe (imaging depth [mm] from `bmode`, default the paper's)."""
    return {
        "model": "simulated linear array",
        "type": "linear",
        "orientation": "transverse",
        "depth_mm": (bmode or BModeConfig()).depth_mm,
    }


@dataclass(frozen=True)
class SensorConfig(Config):
    """Sampling, noise and clocks of the recorded streams."""

    ft_rate_hz: float = 500.0
    pose_rate_hz: float = 100.0
    frame_rate_hz: float = 30.0
    force_noise_n: float = 0.08
    torque_noise_nm: float = 0.004
    pose_noise_mm: float = 0.03
    thermal_drift_n_s: float = 0.02
    """Scale of the F/T sensor's slow thermal drift [N/s] (random sign per axis)."""
    stamp_jitter_ms: float = 0.1
    latency_ms: tuple[float, float] = (1.0, 1.6)
    force_offset_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Residual bias of the force reading after taring (x, y, z) [N]."""
    torque_offset_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Residual bias of the torque reading (x, y, z) [N m]."""
    reports: str = "on_probe"
    """Sign convention: 'on_probe' (the force the tissue exerts on the probe: contact along −z, friction
    against the motion) or 'on_tissue' (the force the probe exerts on the tissue: every sign flipped)."""


@dataclass(frozen=True)
class SimulationConfig(Config):
    """Everything that shapes a simulated session besides the subject."""

    protocol: ScanProtocol = field(default_factory=ScanProtocol)
    contact: ContactModel = field(default_factory=ContactModel)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    corruptions: CorruptionRates = field(default_factory=CorruptionRates)
    frame_size: tuple[int, int] = (800, 600)
    """Frame width × height [px] (the paper's frame grabber: 800 × 600)."""
    frames: bool = True
    heading_deg: float = 90.0
    """Scan direction in the robot base xy plane (90°: along base +y)."""
    start_position_m: tuple[float, float, float] = (0.55, -0.10, 0.25)
    sensor_yaw_deg: float = 0.0
    """Rotation of the F/T sensor about the probe axis relative to the scan direction."""
    bmode: BModeConfig | None = None
    """Scanner and tissue parameters of the frames (None: the paper's probe at `frame_size`); rendered at
    the size the `display` asks for."""
    display: DisplayConfig | None = None
    """Frame grabber: letterbox, overlays, resolution, JPEG (None: the raw scanner image fills the frame)."""
    stiffness_scale: float = 1.0
    """Multiplies the subject's tissue stiffness (between-session variation of contact mechanics)."""
    coupling: float = 1.0
    """Baseline gel coupling [0, 1] (below 1: reverberation bands near the skin), times the corruptions'."""
    randomisation: dict[str, Any] | None = None
    """What a randomisation family drew for this session, recorded in the metadata (`extra.randomisation`)."""


@dataclass(frozen=True)
class SimulatedSession:
    """Where a simulated session was written and the truth behind it."""

    path: Path
    session_id: str
    subject: Subject
    corruptions: SessionCorruptions
    duration_s: float
    n_frames: int
    labels: dict[str, Any]
    metadata: dict[str, Any]


def heading_rotation(heading_deg: float) -> FloatArray:
    """Probe frame in the base frame: z down into the patient, y along the scan, x = y × z."""
    h = np.deg2rad(heading_deg)
    y = np.array([np.cos(h), np.sin(h), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(y, z), y, z])


def _quaternion(r: FloatArray) -> FloatArray:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(r).as_quat(), dtype=np.float64)


def _stamps(
    rng: np.random.Generator,
    t_s: FloatArray,
    sensors: SensorConfig,
    start_ns: int,
    offset_ms: float = 0.0,
    skew_ppm: float = 0.0,
) -> tuple[Int64Array, Int64Array]:
    """Header stamps (device clock, jittered) and log times (receive times) for sample times `t_s`."""
    device = t_s * (1.0 + skew_ppm * 1e-6) + offset_ms * 1e-3
    header = device + rng.normal(0.0, sensors.stamp_jitter_ms * 1e-3, len(t_s))
    lo, hi = sensors.latency_ms
    log = t_s + rng.uniform(lo, hi, len(t_s)) * 1e-3
    log = np.maximum.accumulate(log)
    header_ns = start_ns + np.round(header * 1e9).astype(np.int64)
    log_ns = start_ns + np.round(log * 1e9).astype(np.int64)
    return np.maximum.accumulate(header_ns), log_ns


def write_robot_streams(
    w: SessionWriter,
    state: ScanState,
    config: SimulationConfig,
    rng: np.random.Generator,
    start_ns: int,
    *,
    origin_m: FloatArray,
    path_dir: FloatArray,
    probe_rotation: FloatArray,
    wander_mm: float,
) -> None:
    """Pose (100 Hz) and wrench (500 Hz) of a simulated path: the probe moves `state.s_mm` along the unit
    vector `path_dir` from `origin_m` [m] in the base frame, wanders up to `wander_mm` across it, follows
    the surface in z; the wrench gains sensor noise, thermal drift and the sensor's mounting yaw."""
    sensors = config.sensors
    duration = float(state.t_s[-1])
    t_pose = np.arange(0.0, duration, 1.0 / sensors.pose_rate_hz)
    along = np.interp(t_pose, state.t_s, state.s_mm)
    z = np.interp(t_pose, state.t_s, state.z_probe_mm)
    sideways = wander_mm * np.sin(2 * np.pi * t_pose / max(duration, 1.0) * rng.uniform(0.5, 1.5))
    local = np.c_[sideways, along, z] + rng.normal(0.0, sensors.pose_noise_mm, (len(t_pose), 3))
    across = np.array([-path_dir[1], path_dir[0], 0.0])
    position = (
        origin_m
        + (
            np.outer(local[:, 0], across)
            + np.outer(local[:, 1], path_dir)
            + np.outer(local[:, 2], [0.0, 0.0, 1.0])
        )
        * 1e-3
    )
    header, log = _stamps(rng, t_pose, sensors, start_ns)
    w.write_pose(header, position, np.tile(_quaternion(probe_rotation), (len(t_pose), 1)), log_t_ns=log)

    yaw = np.deg2rad(config.sensor_yaw_deg)
    sensor_rot = np.array(
        [[np.cos(yaw), np.sin(yaw), 0.0], [-np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
    )
    t_ft = np.arange(0.0, duration, 1.0 / sensors.ft_rate_hz)
    force = np.column_stack([np.interp(t_ft, state.t_s, state.force_sensor_n[:, i]) for i in range(3)])
    torque = np.column_stack([np.interp(t_ft, state.t_s, state.torque_sensor_nm[:, i]) for i in range(3)])
    drift = np.outer(t_ft, rng.uniform(-1.0, 1.0, 3) * sensors.thermal_drift_n_s)
    if sensors.reports == "on_tissue":  # the probe's force on the tissue: the reaction, reversed
        force, torque = -force, -torque
    elif sensors.reports != "on_probe":
        raise InputError(f"unknown sensor convention {sensors.reports!r} (on_probe, on_tissue)")
    force = (force + drift) @ sensor_rot.T + rng.normal(0.0, sensors.force_noise_n, force.shape)
    torque = torque @ sensor_rot.T + rng.normal(0.0, sensors.torque_noise_nm, torque.shape)
    if any(sensors.force_offset_n) or any(sensors.torque_offset_nm):
        force = force + np.asarray(sensors.force_offset_n)
        torque = torque + np.asarray(sensors.torque_offset_nm)
    header, log = _stamps(rng, t_ft, sensors, start_ns)
    w.write_wrench(header, force, torque, log_t_ns=log)


def _crossing_times(state: ScanState, s_mm: float) -> float:
    """First time [s] the probe centre reaches `s_mm` (the scan may pause or reverse a little)."""
    reached = state.s_mm >= s_mm
    idx = int(np.argmax(reached)) if reached.any() else len(state.t_s) - 1
    return float(state.t_s[idx])


def level_labels(subject: Subject, state: ScanState, start_ns: int) -> dict[str, Any]:
    """The truth: each level's spinous-process extent along the scan [mm, from where the scan starts] and
    when the probe first crossed it. Only levels whose whole extent the probe passed over are labelled: a
    scan that starts above the sacrum or stops before L1 lacks the levels it did not scan."""
    levels = []
    s0, s_min, s_max = float(state.s_mm[0]), float(state.s_mm.min()), float(state.s_mm.max())
    for v in subject.vertebrae:
        if v.end_mm > s_max or v.start_mm < s_min:
            continue
        levels.append(
            {
                "level": v.level,
                "start_mm": round(v.start_mm - s0, 3),
                "end_mm": round(v.end_mm - s0, 3),
                "start_ns": start_ns + round(_crossing_times(state, v.start_mm) * 1e9),
                "end_ns": start_ns + round(_crossing_times(state, v.end_mm) * 1e9),
            }
        )
    return {
        "schema_version": 1,
        "levels": levels,
        "facets": [],
        "coordinate": {"axis": "scan arc length from the first pose sample", "time_base": "header"},
        "annotator": "spinefuse.sim (ground truth from the simulated anatomy)",
    }


def simulate_session(
    subject: Subject,
    out_path: str | Path,
    *,
    config: SimulationConfig | None = None,
    seed: int = 0,
    session_id: str | None = None,
    dataset: int | str | None = None,
    progress: CountProgress | None = None,
) -> SimulatedSession:
    """Simulate one transverse scan of `subject` and write it to `out_path` (MCAP, atomically).

    The same subject, config and seed give a byte-identical file. `progress(done, total)` is called per frame.
    """
    config = config or SimulationConfig()
    out_path = Path(out_path)
    rng = np.random.default_rng(seed)
    protocol = config.protocol
    preview_length = protocol.length_mm or (subject.span_mm - protocol.start_mm)
    approx_duration = protocol.settle_s + protocol.hold_end_s + preview_length / protocol.speed_mm_s + 1.0
    n_frames_approx = int(approx_duration * config.sensors.frame_rate_hz)
    corruptions = draw_corruptions(
        rng, config.corruptions, bmi=subject.bmi, duration_s=approx_duration, n_frames=n_frames_approx
    )
    scanned = subject
    if corruptions.muscularity_boost:
        scanned = replace(
            subject,
            muscularity=min(1.0, subject.muscularity + corruptions.muscularity_boost),
            tissue_stiffness_n_mm=subject.tissue_stiffness_n_mm * (1 + corruptions.muscularity_boost),
        )
    if config.stiffness_scale != 1.0:
        scanned = replace(
            scanned, tissue_stiffness_n_mm=scanned.tissue_stiffness_n_mm * config.stiffness_scale
        )
    state = simulate_scan(scanned, protocol, config.contact, corruptions.motion, rng=rng)
    session_id = (
        session_id or f"{subject.subject_id}-{protocol.force_setpoint_n:g}N-{protocol.speed_mm_s:g}mms"
    )
    start_ns = EPOCH_NS + int(rng.integers(0, 365 * 86_400)) * 1_000_000_000
    duration = float(state.t_s[-1])
    labels = level_labels(subject, state, start_ns)
    metadata = session_metadata(subject, config, seed, session_id, dataset, corruptions, duration)

    n_frames = 0
    with SessionWriter(
        out_path, metadata=metadata, labels=labels, frame_id="base", sensor_frame_id="ft_sensor"
    ) as w:
        heading = heading_rotation(config.heading_deg)[:, 1]
        write_robot_streams(
            w,
            state,
            config,
            rng,
            start_ns,
            origin_m=np.asarray(config.start_position_m),
            path_dir=heading,
            probe_rotation=heading_rotation(config.heading_deg),
            wander_mm=0.6,
        )
        if config.frames:
            n_frames = write_frame_stream(
                w,
                state,
                config,
                corruptions,
                rng,
                start_ns,
                _transverse_renderer(scanned, config, corruptions, seed),
                progress,
            )
    return SimulatedSession(out_path, session_id, subject, corruptions, duration, n_frames, labels, metadata)


FrameRenderer = Callable[[float, float], npt.NDArray[np.uint8]]
"""A frame from the probe's position along its path [mm] and the tissue compression [mm]."""


def write_frame_stream(
    w: SessionWriter,
    state: ScanState,
    config: SimulationConfig,
    corruptions: SessionCorruptions,
    rng: np.random.Generator,
    start_ns: int,
    render: FrameRenderer,
    progress: CountProgress | None = None,
) -> int:
    """Frames at the frame rate on the frame grabber's clock, dropped frames left out; returns how many."""
    sensors = config.sensors
    t_frames = np.arange(0.0, float(state.t_s[-1]), 1.0 / sensors.frame_rate_hz)
    header, log = _stamps(
        rng, t_frames, sensors, start_ns, corruptions.frame_clock_offset_ms, corruptions.frame_clock_skew_ppm
    )
    dropped = set(corruptions.dropped_frames)
    along = np.interp(t_frames, state.t_s, state.s_mm)
    squeeze = np.interp(t_frames, state.t_s, state.indentation_mm)
    written = 0
    for i in range(len(t_frames)):
        if progress is not None:
            progress(i + 1, len(t_frames))
        if i in dropped:
            continue
        w.write_frame(int(header[i]), render(float(along[i]), float(squeeze[i])), log_t_ns=int(log[i]))
        written += 1
    return written


def _transverse_renderer(
    subject: Subject, config: SimulationConfig, corruptions: SessionCorruptions, seed: int
) -> FrameRenderer:
    from .bmode import BModeRenderer

    width, height = config.frame_size
    grabber = None
    if config.display is not None and not config.display.is_identity:
        grabber = FrameGrabber(config.display, config.frame_size, seed=seed + 1)
    render_w, render_h = grabber.render_size if grabber is not None else (width, height)
    scanner = (config.bmode or BModeConfig()).with_frame_size(render_w, render_h)
    renderer = BModeRenderer(scanner, seed=seed)
    coupling = corruptions.coupling * config.coupling

    def render(s_mm: float, squeeze_mm: float) -> npt.NDArray[np.uint8]:
        image = renderer.render(
            cross_section(subject, s_mm, squeeze_mm),
            visibility=corruptions.visibility,
            coupling=coupling,
            device_noise=corruptions.device_noise,
        )
        return image if grabber is None else grabber.grab(image)

    return render


def session_metadata(
    subject: Subject,
    config: SimulationConfig,
    seed: int,
    session_id: str,
    dataset: int | str | None,
    corruptions: SessionCorruptions,
    duration_s: float,
) -> dict[str, Any]:
    protocol = config.protocol
    doc: dict[str, Any] = {
        "schema_version": 1,
        "subject_id": subject.subject_id,
        "session_id": session_id,
        "bmi": subject.bmi,
        "sex": subject.sex,
        "force_setpoint_n": protocol.force_setpoint_n,
        "speed_mm_s": protocol.speed_mm_s,
        "scan_direction": "cranial",
        "probe": transverse_probe(config.bmode),
        "robot": {"model": SIM_ROBOT_MODEL, "controller": "z admittance force control"},
        "sensor": {"model": SIM_SENSOR_MODEL, "frame_id": "ft_sensor"},
        "simulated": True,
        "simulator": {"name": "spinefuse.sim", "version": __version__, "seed": int(seed)},
        "operator_notes": "Simulated session: every value comes from spinefuse's simulator, not a person.",
        "extra": {
            "subject": {
                "muscularity": subject.muscularity,
                "skin_mm": subject.skin_mm,
                "fat_mm": subject.fat_mm,
                "muscle_mm": subject.muscle_mm,
                "tissue_stiffness_n_mm": subject.tissue_stiffness_n_mm,
                "lordosis_mm": subject.lordosis_mm,
                "sacrum_end_mm": subject.sacrum_end_mm,
            },
            "corruptions": corruptions.describe(),
            "duration_s": round(duration_s, 3),
            "frame_size": list(config.frame_size),
            "heading_deg": config.heading_deg,
            "sensor_yaw_deg": config.sensor_yaw_deg,
        },
    }
    if config.randomisation is not None:
        doc["extra"]["randomisation"] = config.randomisation
    if dataset is not None:
        doc["dataset"] = dataset
    return doc

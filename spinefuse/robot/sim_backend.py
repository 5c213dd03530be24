"""A simulated robot for closed-loop capture: the driver's commands move a probe over a `spinefuse.sim`
subject, step by step, and the tissue pushes back.

What comes from `spinefuse.sim` (not re-derived here): the subject and its back surface along the spine
(`dynamics.surface_height`: lordosis and the bony relief at the current compression, averaged over the probe
footprint) and across it (`sweep.lateral_surface`), the probe-tissue contact parameters (`ContactModel`),
the sensor rates and noise (`SensorConfig`), and the frames (`BModeRenderer` transverse,
`SagittalRenderer` once the probe is turned along the spine). What is simulated here, at `dt_s` (1 kHz),
is the same contact law as `spinefuse.sim.dynamics`, evaluated one step at a time so that a controller can
close the loop on it:

* the robot: the probe's velocity follows the commanded twist with a first-order servo lag
  (`servo_time_s`); there is no timeout in the robot itself: a twist is held until the next command,
  which is what the driver's watchdog is for;
* the tissue: indentation δ = h(s, x) − z_probe, normal force k δ + k₂ δ² + c δ̇ along the surface normal,
  a viscoelastic friction state building towards −μ F_n against the motion, the probe's inertia;
* the sensor: the force the environment exerts on the probe in the probe frame (z into the patient, so
  contact reads as −z), plus thermal drift and noise; torque is the lever arm times the force.

Faults for tests: `ForceSpike` (an extra normal force, e.g. the subject pushing back) at a given time.
Gravity is taken as compensated by the sensor. Without contact the frame grabber delivers black frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from .. import __version__
from ..arrays import FloatArray
from ..config import Config
from ..sim.anatomy import Subject, cross_section, sample_subject
from ..sim.dynamics import ContactModel, surface_height
from ..sim.session import (
    EPOCH_NS,
    SIM_ROBOT_MODEL,
    SIM_SENSOR_MODEL,
    SensorConfig,
    SimulationConfig,
    transverse_probe,
)
from ..sim.sweep import lateral_surface, sweep_probe
from .backend import BackendInfo, CapturedFrame, PoseSample, RobotState, Samples, WrenchSample
from .protocol import UP, Vec3

_SIM = SimulationConfig()


@dataclass(frozen=True)
class ForceSpike(Config):
    """An extra normal force on the probe: a sin² pulse of peak `force_n` [N] lasting `duration_s` [s],
    starting `at_s` [s] after the backend was created."""

    at_s: float
    force_n: float
    duration_s: float = 0.05


@dataclass(frozen=True)
class SimBackendConfig(Config):
    """The simulated robot, subject placement and sensors (the simulator's defaults)."""

    contact: ContactModel = field(default_factory=ContactModel)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    frame_size: tuple[int, int] = _SIM.frame_size
    """Frame width × height [px]."""
    frames: bool = True
    heading_deg: float = _SIM.heading_deg
    """Direction of the subject's spine (caudal → cranial) in the base xy plane (90°: base +y)."""
    skin_origin_m: Vec3 = _SIM.start_position_m
    """The skin on the midline at the start of the spine model (s = 0, over the sacrum) [m, base frame]."""
    home_clearance_mm: float = 20.0
    """Where the probe starts: this far above `skin_origin_m` [mm]."""
    dt_s: float = 1e-3
    servo_time_s: float = 0.01
    faults: tuple[ForceSpike, ...] = ()


def probe_rotation(heading_deg: float) -> FloatArray:
    """Probe frame in the base frame for a probe pointing down: z down into the patient, y along
    `heading_deg` in the base xy plane, x = y × z (the convention of `spinefuse.sim.session`)."""
    h = math.radians(heading_deg)
    y = np.array([math.cos(h), math.sin(h), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(y, z), y, z])


def _rotation_step(omega_dt: FloatArray) -> FloatArray:
    """Rotation matrix of the rotation vector `omega_dt` (Rodrigues)."""
    angle = float(np.linalg.norm(omega_dt))
    if angle < 1e-15:
        return np.eye(3)
    k = omega_dt / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.asarray(np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx))


def _quaternion(r: FloatArray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(r).as_quat()
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


class _UniformTable:
    """Linear interpolation on a uniform grid with plain floats (edge values outside it)."""

    def __init__(self, grid: FloatArray, values: FloatArray) -> None:
        self._x0 = float(grid[0])
        self._inv_dx = 1.0 / float(grid[1] - grid[0])
        self._values = [float(v) for v in values]
        self._last = len(self._values) - 1

    def __call__(self, x: float) -> float:
        u = (x - self._x0) * self._inv_dx
        if u <= 0.0:
            return self._values[0]
        i = int(u)
        if i >= self._last:
            return self._values[self._last]
        f = u - i
        return self._values[i] * (1.0 - f) + self._values[i + 1] * f


class _Tables(NamedTuple):
    along: _UniformTable
    along_slope: _UniformTable
    across: _UniformTable
    across_slope: _UniformTable


class SimBackend:
    """A `RobotBackend` over a simulated subject (see the module docstring)."""

    def __init__(self, subject: Subject, config: SimBackendConfig | None = None, *, seed: int = 0) -> None:
        self.subject = subject
        self.config = config or SimBackendConfig()
        self.seed = int(seed)
        cfg = self.config
        self._rng = np.random.default_rng(seed)
        self._dt = float(cfg.dt_s)
        self._origin = np.asarray(cfg.skin_origin_m, dtype=np.float64)
        self._r0 = probe_rotation(cfg.heading_deg)
        self.spine_direction: FloatArray = self._r0[:, 1].copy()
        self.left_direction: FloatArray = np.array([-self.spine_direction[1], self.spine_direction[0], 0.0])
        """The prone subject's left, seen from above (as in `spinefuse.sim.sweep`)."""
        self._start_ns = EPOCH_NS + int(self._rng.integers(0, 365 * 86_400)) * 1_000_000_000
        # robot
        self._step_count = 0
        self._t_target = 0.0
        self._origin_f = [float(c) for c in self._origin]
        self._spine_f = [float(c) for c in self.spine_direction]
        self._left_f = [float(c) for c in self.left_direction]
        self._p = [float(c) for c in self._origin + UP * cfg.home_clearance_mm * 1e-3]
        self._r = self._r0.copy()
        self._rt = tuple(tuple(float(c) for c in row) for row in self._r.T)
        self._quat: tuple[float, float, float, float] | None = None
        self._v = [0.0, 0.0, 0.0]
        self._w = [0.0, 0.0, 0.0]
        self._v_cmd = [0.0, 0.0, 0.0]
        self._w_cmd = [0.0, 0.0, 0.0]
        self.stop_count = 0
        # tissue
        self._delta = 0.0
        self._shear = [0.0, 0.0, 0.0]
        self._force_true = [0.0, 0.0, 0.0]
        self._faults = list(cfg.faults)
        self._grid_s = np.arange(-40.0, subject.span_mm + 80.0, 0.25)
        self._grid_x = np.arange(-80.0, 80.25, 0.25)
        rough = np.convolve(self._rng.standard_normal(len(self._grid_s) + 48), np.hanning(49), mode="valid")
        self._roughness = (
            cfg.contact.roughness_mm * rough[: len(self._grid_s)] / max(float(rough.std()), 1e-9)
        )
        self._surfaces: dict[float, _Tables] = {}
        # sensors
        sensors = cfg.sensors
        drift = self._rng.uniform(-1.0, 1.0, 3) * sensors.thermal_drift_n_s
        self._drift = (float(drift[0]), float(drift[1]), float(drift[2]))
        self._normals: list[float] = []
        self._uniforms: list[float] = []
        self._normal_at = self._uniform_at = 0
        self._next = {"pose": 0.0, "wrench": 0.0, "frame": 0.0}
        self._last_recv = {"pose": 0, "wrench": 0, "frame": 0}
        self._poses: list[PoseSample] = []
        self._wrenches: list[WrenchSample] = []
        self._frames: list[CapturedFrame] = []
        self._history_t: list[int] = []
        self._history_p: list[tuple[float, float, float]] = []
        self._renderers: dict[str, Any] = {}
        self._emit_samples(0.0)

    @classmethod
    def for_bmi(
        cls, bmi: float, *, seed: int = 0, subject_id: str = "SIM-01", config: SimBackendConfig | None = None
    ) -> SimBackend:
        """A simulated subject of this BMI, drawn as `spinefuse simulate session --bmi B --seed N` does."""
        subject = sample_subject(np.random.default_rng(seed), subject_id, bmi=bmi)
        return cls(subject, config, seed=seed)

    # ------------------------------------------------------------------ placement helpers
    def position_over(self, s_mm: float, clearance_mm: float = 10.0, lateral_mm: float = 0.0) -> FloatArray:
        """A point `clearance_mm` above the skin reference, `s_mm` along the spine from its start [m]."""
        return np.asarray(
            self._origin
            + self.spine_direction * s_mm * 1e-3
            + self.left_direction * lateral_mm * 1e-3
            + UP * clearance_mm * 1e-3
        )

    @property
    def start_ns(self) -> int:
        """The backend clock at its creation (simulated time 0) [ns]."""
        return self._start_ns

    @property
    def scan_length_mm(self) -> float:
        """From the start of the spine model to just past L1 (the simulator's default scan length)."""
        return float(self.subject.span_mm)

    def inject_force_spike(self, force_n: float, duration_s: float = 0.05, delay_s: float = 0.0) -> None:
        """An extra normal force starting `delay_s` from now (a test fault)."""
        self._faults.append(ForceSpike(self._step_count * self._dt + delay_s, force_n, duration_s))

    # ------------------------------------------------------------------ RobotBackend
    @property
    def info(self) -> BackendInfo:
        s = self.subject
        return BackendInfo(
            name="sim",
            robot_model=SIM_ROBOT_MODEL,
            controller="spinefuse.robot driver: Cartesian twist, z admittance force control (closed loop)",
            sensor_model=SIM_SENSOR_MODEL,
            base_frame_id="base",
            sensor_frame_id="ft_sensor",
            probe=transverse_probe(),
            sweep_probe=sweep_probe(),
            simulated=True,
            simulator={"name": "spinefuse.sim", "version": __version__, "seed": self.seed},
            subject={
                "subject_id": s.subject_id,
                "bmi": s.bmi,
                "sex": s.sex,
                "extra": {
                    "muscularity": s.muscularity,
                    "skin_mm": s.skin_mm,
                    "fat_mm": s.fat_mm,
                    "muscle_mm": s.muscle_mm,
                    "tissue_stiffness_n_mm": s.tissue_stiffness_n_mm,
                    "lordosis_mm": s.lordosis_mm,
                    "sacrum_end_mm": s.sacrum_end_mm,
                },
            },
        )

    def now_ns(self) -> int:
        return self._start_ns + round(self._step_count * self._dt * 1e9)

    def state(self) -> RobotState:
        pose = self._last_pose
        wrench = self._last_wrench
        force = np.asarray(wrench.force_n)
        return RobotState(
            t_ns=max(pose.t_ns, wrench.t_ns),
            position_m=np.asarray(pose.position_m),
            orientation_xyzw=np.asarray(pose.orientation_xyzw),
            force_n=force,
            torque_nm=np.asarray(wrench.torque_nm),
            velocity_m_s=np.asarray(self._v, dtype=np.float64),
            contact_force_n=float(-force[2]),
        )

    def samples(self) -> Samples:
        out = Samples(self._poses, self._wrenches)
        self._poses, self._wrenches = [], []
        return out

    def frames(self) -> list[CapturedFrame]:
        out, self._frames = self._frames, []
        return out

    def command_twist(self, linear_m_s: FloatArray, angular_rad_s: FloatArray) -> None:
        self._v_cmd = [float(c) for c in np.asarray(linear_m_s, dtype=np.float64).reshape(3)]
        self._w_cmd = [float(c) for c in np.asarray(angular_rad_s, dtype=np.float64).reshape(3)]

    def stop(self) -> None:
        self._v_cmd = [0.0, 0.0, 0.0]
        self._w_cmd = [0.0, 0.0, 0.0]
        self.stop_count += 1

    def wait(self, duration_s: float) -> None:
        self._t_target += max(0.0, float(duration_s))
        while self._step_count * self._dt < self._t_target - 1e-9:
            self._step()

    def close(self) -> None:
        self.stop()

    # ------------------------------------------------------------------ truth
    def truth_labels(
        self, start_ns: int, end_ns: int, first_position_m: FloatArray, direction: FloatArray
    ) -> dict[str, Any] | None:
        """Labels (data_schema) for the span recorded between `start_ns` and `end_ns`: level extents for a
        scan along the spine, facet planes for a sweep across it; positions along `direction` from
        `first_position_m` (the first recorded pose), times when the probe centre crossed them (header)."""
        t = np.asarray(self._history_t, dtype=np.int64)
        keep = (t >= start_ns) & (t <= end_ns)
        if keep.sum() < 2:
            return None
        t = t[keep]
        p = np.asarray(self._history_p)[keep]
        d = np.asarray(direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        p0 = np.asarray(first_position_m, dtype=np.float64)
        along = (p - p0) @ d * 1e3
        reached = float(np.max(along))

        def crossing_ns(position_mm: float) -> int:
            idx = int(np.argmax(along >= position_mm)) if np.any(along >= position_mm) else len(t) - 1
            return int(t[idx])

        doc: dict[str, Any] = {
            "schema_version": 1,
            "levels": [],
            "facets": [],
            "coordinate": {"axis": "scan arc length from the first pose sample", "time_base": "header"},
            "annotator": "spinefuse.sim (ground truth from the simulated anatomy)",
        }
        cos = float(d @ self.spine_direction)
        if abs(cos) >= math.cos(math.radians(45.0)):
            s0 = float((p0 - self._origin) @ self.spine_direction) * 1e3
            for v in self.subject.vertebrae:
                a, b = sorted(((v.start_mm - s0) * cos, (v.end_mm - s0) * cos))
                if a < 0.0 or b > reached:
                    continue
                doc["levels"].append(
                    {
                        "level": v.level,
                        "start_mm": round(a, 3),
                        "end_mm": round(b, 3),
                        "start_ns": crossing_ns(a),
                        "end_ns": crossing_ns(b),
                    }
                )
            return doc
        s_mid = float((p.mean(axis=0) - self._origin) @ self.spine_direction) * 1e3
        vertebra = min(self.subject.vertebrae, key=lambda v: abs(v.centre_mm - s_mid))
        for side, sign in (("right", -1.0), ("left", 1.0)):
            plane = (
                self._origin
                + self.spine_direction * vertebra.centre_mm * 1e-3
                + self.left_direction * sign * vertebra.facet_offset_mm * 1e-3
            )
            position = float((plane - p0) @ d) * 1e3
            if 0.0 <= position <= reached:
                doc["facets"].append(
                    {
                        "level": vertebra.level,
                        "side": side,
                        "position_mm": round(position, 3),
                        "t_ns": crossing_ns(position),
                    }
                )
        doc["facets"].sort(key=lambda f: f["position_mm"])
        return doc

    # ------------------------------------------------------------------ physics
    def _surface(self, s_mm: float, x_mm: float, compression_mm: float) -> tuple[float, float, float]:
        """Skin height [mm] above the reference at (s along the spine, x to the left) and its slopes."""
        key = min(15.0, max(0.0, round(compression_mm * 2.0) / 2.0))
        tables = self._surfaces.get(key)
        if tables is None:
            along = surface_height(self.subject, self._grid_s, key, self.config.contact.footprint_mm)
            along = along + self._roughness
            across = np.asarray(lateral_surface(self.subject, 0.0)(self._grid_x, key), dtype=np.float64)
            across = across - float(np.interp(0.0, self._grid_x, across))
            tables = _Tables(
                _UniformTable(self._grid_s, along),
                _UniformTable(self._grid_s, np.gradient(along, self._grid_s)),
                _UniformTable(self._grid_x, across),
                _UniformTable(self._grid_x, np.gradient(across, self._grid_x)),
            )
            self._surfaces[key] = tables
        return (
            tables.along(s_mm) + tables.across(x_mm),
            tables.along_slope(s_mm),
            tables.across_slope(x_mm),
        )

    def _spike_force(self, t_s: float) -> float:
        total = 0.0
        for f in self._faults:
            u = (t_s - f.at_s) / f.duration_s
            if 0.0 <= u <= 1.0:
                total += f.force_n * math.sin(math.pi * u) ** 2
        return total

    def _step(self) -> None:
        """One time step (plain floats: this runs a thousand times per simulated second)."""
        cfg, dt, contact = self.config, self._dt, self.config.contact
        alpha = min(1.0, dt / cfg.servo_time_s)
        v, w, p = self._v, self._w, self._p
        # first-order servo; a velocity within 1e-9 of its command has arrived (no endless tail)
        dv = [(c - x) * alpha if abs(c - x) > 1e-9 else c - x for c, x in zip(self._v_cmd, v, strict=True)]
        v = [v[0] + dv[0], v[1] + dv[1], v[2] + dv[2]]
        w = [x + (c - x) * alpha if abs(c - x) > 1e-9 else c for c, x in zip(self._w_cmd, w, strict=True)]
        p = [p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt]
        self._v, self._w, self._p = v, w, p
        if w[0] != 0.0 or w[1] != 0.0 or w[2] != 0.0:
            self._r = _rotation_step(np.asarray(w) * dt) @ self._r
            self._rt = tuple(tuple(float(c) for c in row) for row in self._r.T)
            self._quat = None
        self._step_count += 1
        t_s = self._step_count * dt

        o, sd, ld = self._origin_f, self._spine_f, self._left_f
        rel = [(p[i] - o[i]) * 1e3 for i in range(3)]
        s_mm = rel[0] * sd[0] + rel[1] * sd[1] + rel[2] * sd[2]
        x_mm = rel[0] * ld[0] + rel[1] * ld[1] + rel[2] * ld[2]
        h, slope_s, slope_x = self._surface(s_mm, x_mm, self._delta)
        delta = max(0.0, h - rel[2])
        f_n = 0.0
        if delta > 0.0:
            f_n = contact.reaction_n(self.subject.tissue_stiffness_n_mm, delta, (delta - self._delta) / dt)
        self._delta = delta
        f_n += self._spike_force(t_s)
        # reaction along the surface normal (base frame; up is +z)
        normal = [-slope_s * sd[i] - slope_x * ld[i] for i in range(3)]
        normal[2] += 1.0
        scale = f_n / math.sqrt(normal[0] ** 2 + normal[1] ** 2 + normal[2] ** 2)
        # viscoelastic friction against the horizontal motion [mm/s]
        vx, vy = v[0] * 1e3, v[1] * 1e3
        speed = math.hypot(vx, vy)
        gain = float(contact.friction_target_n(f_n, speed)) / speed if speed > 1e-9 else 0.0
        target = (-gain * vx, -gain * vy, 0.0)
        relax = dt / contact.shear_time_s
        self._shear = [x + (g - x) * relax for x, g in zip(self._shear, target, strict=True)]
        inertia = contact.probe_mass_kg / dt  # m a, with a = dv / dt
        base = [normal[i] * scale + self._shear[i] - inertia * dv[i] for i in range(3)]
        rt = self._rt
        self._force_true = [rt[i][0] * base[0] + rt[i][1] * base[1] + rt[i][2] * base[2] for i in range(3)]
        self._emit_samples(t_s)

    # ------------------------------------------------------------------ sensors
    def _normal(self) -> float:
        """The next standard-normal draw (drawn in blocks: one numpy call per few thousand samples)."""
        if self._normal_at >= len(self._normals):
            self._normals = self._rng.standard_normal(4096).tolist()
            self._normal_at = 0
        self._normal_at += 1
        return self._normals[self._normal_at - 1]

    def _uniform(self) -> float:
        if self._uniform_at >= len(self._uniforms):
            self._uniforms = self._rng.random(4096).tolist()
            self._uniform_at = 0
        self._uniform_at += 1
        return self._uniforms[self._uniform_at - 1]

    def _stamp(self, stream: str, t_s: float) -> tuple[int, int]:
        lo, hi = self.config.sensors.latency_ms
        t_ns = self._start_ns + round(t_s * 1e9)
        recv = max(self._last_recv[stream] + 1, t_ns + round((lo + (hi - lo) * self._uniform()) * 1e6))
        self._last_recv[stream] = recv
        return t_ns, recv

    def _emit_samples(self, t_s: float) -> None:
        sensors = self.config.sensors
        eps = 1e-9
        if t_s >= self._next["wrench"] - eps:
            self._next["wrench"] += 1.0 / sensors.ft_rate_hz
            fx, fy, fz = self._force_true
            dx, dy, dz = self._drift
            sf, st = sensors.force_noise_n, sensors.torque_noise_nm
            lever = self.config.contact.lever_m
            t_ns, recv = self._stamp("wrench", t_s)
            sample = WrenchSample(
                t_ns,
                recv,
                (
                    fx + dx * t_s + sf * self._normal(),
                    fy + dy * t_s + sf * self._normal(),
                    fz + dz * t_s + sf * self._normal(),
                ),
                (-lever * fy + st * self._normal(), lever * fx + st * self._normal(), st * self._normal()),
            )
            self._wrenches.append(sample)
            self._last_wrench = sample
        if t_s >= self._next["pose"] - eps:
            self._next["pose"] += 1.0 / sensors.pose_rate_hz
            sp = sensors.pose_noise_mm * 1e-3
            px, py, pz = self._p
            t_ns, recv = self._stamp("pose", t_s)
            if self._quat is None:
                self._quat = _quaternion(self._r)
            position = (px + sp * self._normal(), py + sp * self._normal(), pz + sp * self._normal())
            pose = PoseSample(t_ns, recv, position, self._quat)
            self._poses.append(pose)
            self._last_pose = pose
            self._history_t.append(t_ns)
            self._history_p.append((px, py, pz))
        if self.config.frames and t_s >= self._next["frame"] - eps:
            self._next["frame"] += 1.0 / sensors.frame_rate_hz
            t_ns, recv = self._stamp("frame", t_s)
            self._frames.append(CapturedFrame(t_ns, recv, self._render()))

    def _render(self) -> npt.NDArray[np.uint8]:
        width, height = self.config.frame_size
        if self._delta <= 0.05:  # no coupling gel contact: nothing comes back
            return np.zeros((height, width), dtype=np.uint8)
        rel = (np.asarray(self._p) - self._origin) * 1e3
        s_mm = float(rel @ self.spine_direction)
        x_mm = float(rel @ self.left_direction)
        transverse = abs(float(self._r[:, 1] @ self.spine_direction)) >= math.cos(math.radians(45.0))
        if transverse:
            if "transverse" not in self._renderers:
                from ..sim.bmode import BModeRenderer
                from ..sim.bmode_config import BModeConfig

                self._renderers["transverse"] = BModeRenderer(
                    BModeConfig(width_px=width, height_px=height), seed=self.seed
                )
            image = self._renderers["transverse"].render(cross_section(self.subject, s_mm, self._delta))
        else:
            from ..sim.sagittal import SagittalRenderer, sagittal_config, sagittal_section

            if "sagittal" not in self._renderers:
                self._renderers["sagittal"] = SagittalRenderer(
                    replace(sagittal_config(), width_px=width, height_px=height), seed=self.seed
                )
            image = self._renderers["sagittal"].render(
                sagittal_section(self.subject, s_mm, x_mm, self._delta)
            )
        return np.asarray(image, dtype=np.uint8)

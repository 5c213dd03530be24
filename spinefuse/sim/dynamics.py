"""Scan dynamics: the robot's motion along the spine, z force control on compliant tissue, the wrench.

Model (1 kHz internal step):

* Motion along the spine `s(t)`: hold in contact while the force settles, a trapezoidal velocity profile
  (acceleration, constant protocol speed, deceleration), hold.
* Back surface height `h(s)` = lordosis + bony relief carried through the soft tissue (`anatomy`), averaged
  over the probe footprint along the spine; the relief is evaluated at the tissue compression the set point
  causes, so a higher set point brings out sharper bony features.
* Tissue: normal force `F_n = k δ + k₂ δ² + c δ̇` for indentation `δ = h(s) − z_probe` [mm].
* Force control: an admittance law `ż_probe = −K (F_set − F_n)` with `K = 2π f_bw / k`, i.e. a closed loop
  of finite bandwidth `f_bw`; it lags the surface, so bumps also show in the normal force. Optionally
  (`ContactModel.path_stiffness_n_mm`, off by default) an impedance controller's spring `K_c` to a planned
  straight path `z_ref`: `ż_probe = −K (F_set − F_n + K_c (z_probe − z_ref))`, which leaves a tracking error
  of the force where the back departs from the path.
* The reaction is normal to the local surface (slope θ = dh/ds): a tangential component
  `−F_n sin θ` that rises on the caudal flank of a spinous process, crosses zero at its apex and reverses on
  the cranial flank, plus viscoelastic shear/friction: a first-order state that builds towards `−μ F_n`
  after the start (the low-frequency drift the paper removes) and relaxes after the stop, plus the probe's
  inertia during acceleration.
* Subject motion (a corruption): brief displacements of the back surface.
* Optionally (domain randomisation): a start further along the spine, pauses and small reversals of the
  motion (`event_profile`), a delayed force feedback (`ContactModel.lag_s`), and, all off by default (the
  paper's subjects held their breath and its probe stood normal to the skin):
  - breathing (`ContactModel.breathing_mm`, `breathing_hz`): the back surface rises and falls along the
    probe axis at the respiratory rate, with breath-to-breath variation of rate and depth; the force loop
    of finite bandwidth follows it only in part, so it modulates the contact force;
  - probe tilt (`ContactModel.tilt_deg`): the probe axis pitched in the scan plane away from the surface
    normal, so that the normal reaction has a component F_n sin(tilt) along the sensor's y;
  - stick-slip at the skin (`ContactModel.stick_slip`): static friction above the kinetic one lets shear
    build elastically in the skin (`skin_shear_stiffness_n_mm` times the distance travelled while stuck)
    until it exceeds the static limit, then slip drops it back: a sawtooth against the motion.

Sensor frame: z along the probe axis into the patient, y along the scan direction (cranial), x lateral;
the sensor reports the force the environment exerts on the probe, so the contact force appears as −z.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..arrays import FloatArray
from ..config import Config
from ..protocol import LOW_SETPOINT_N, OPTIMAL_SPEED_MM_S, SCAN_ACCEL_MM_S2, SCAN_HOLD_END_S, SCAN_SETTLE_S
from .anatomy import Subject

SurfaceFunction = Callable[[FloatArray, float], FloatArray]
"""Back surface height [mm] at positions along the path [mm], given the tissue compression [mm]."""


@dataclass(frozen=True)
class ScanProtocol(Config):
    """The scan the robot performs (paper's Table I values: 2, 10 or 15 N; 12, 20 or 40 mm/s); defaults
    from `spinefuse.protocol`, shared with the capture driver."""

    force_setpoint_n: float = LOW_SETPOINT_N
    speed_mm_s: float = OPTIMAL_SPEED_MM_S
    accel_mm_s2: float = SCAN_ACCEL_MM_S2
    settle_s: float = SCAN_SETTLE_S
    hold_end_s: float = SCAN_HOLD_END_S
    length_mm: float | None = None
    """Distance travelled; default: from the start to just past L1 for the subject."""
    start_mm: float = 0.0
    """Where along the spine the scan starts [mm] (0: the caudal end of the subject's model, over the sacrum;
    beyond the sacrum's end: a partial scan that misses it)."""
    pauses: tuple[tuple[float, float], ...] = ()
    """Stops during the cruise: (distance travelled when it stops [mm], how long it stands [s])."""
    reversals: tuple[tuple[float, float], ...] = ()
    """Small reversals: (distance travelled when it turns [mm], how far it goes back [mm]), then on."""


@dataclass(frozen=True)
class ContactModel(Config):
    """Probe-tissue contact and the robot's z force controller."""

    bandwidth_hz: float = 2.5
    stiffening_n_mm2: float = 0.08
    damping_n_s_mm: float = 0.04
    friction: float = 0.06
    shear_time_s: float = 2.5
    footprint_mm: float = 10.0
    probe_mass_kg: float = 0.6
    lever_m: float = 0.15
    """Distance from the F/T sensor to the probe face (torques are this lever times the contact force)."""
    roughness_mm: float = 0.05
    """RMS height of skin roughness and micro-motion, correlated over ~6 mm along the back."""
    initial_shear_n: float = 1.5
    """Scale of the shear left by placing the probe (random sign and size), relaxing after the start."""
    lag_s: float = 0.0
    """Delay of the force feedback in the controller [s] (sensor filtering and transport)."""
    breathing_mm: float = 0.0
    """Peak-to-peak respiratory displacement of the back surface along the probe axis [mm] (0: breath held,
    as in the paper's protocol)."""
    breathing_hz: float = 0.25
    """Mean respiratory rate [Hz] (adults at rest: 12–20 breaths per minute, 0.2–0.33 Hz)."""
    tilt_deg: float = 0.0
    """Pitch of the probe axis from the surface normal in the scan plane [deg] (signed: + gives +y)."""
    stick_slip: float = 0.0
    """Static friction in excess of the kinetic one, as a fraction of the kinetic `friction` (0: none)."""
    skin_shear_stiffness_n_mm: float = 0.5
    """Tangential stiffness of the stuck skin under the probe footprint [N/mm] (with `stick_slip`)."""
    path_stiffness_n_mm: float = 0.0
    """Stiffness of the controller's virtual spring to its planned path [N/mm] (0: pure force control).
    An impedance controller with a force feed-forward holds the probe to a straight line between the skin
    heights where the scan starts and ends: where the back bulges from that chord by Δh the force departs
    from the set point by Δh times this spring in series with the tissue, until the scan passes on."""

    def reaction_n(self, stiffness_n_mm: float, indent_mm: float, rate_mm_s: float) -> float:
        """Normal reaction [N] of tissue of `stiffness_n_mm` indented by `indent_mm` [mm] at `rate_mm_s`:
        the nonlinear Kelvin-Voigt law k δ + k₂ δ² + c δ̇, never pulling."""
        k = stiffness_n_mm
        return max(
            0.0,
            k * indent_mm + self.stiffening_n_mm2 * indent_mm * indent_mm + self.damping_n_s_mm * rate_mm_s,
        )

    def friction_target_n(self, normal_n: FloatArray | float, speed_mm_s: FloatArray | float) -> FloatArray:
        """Size [N] the viscoelastic friction relaxes towards (against the motion), μ F_n tanh(v / 2 mm/s)."""
        return np.asarray(self.friction * normal_n * np.tanh(np.asarray(speed_mm_s) / 2.0))


@dataclass(frozen=True)
class Motion:
    """Subject-motion transients: times [s], durations [s] and surface displacements [mm]."""

    times_s: tuple[float, ...] = ()
    durations_s: tuple[float, ...] = ()
    amplitudes_mm: tuple[float, ...] = ()
    shear_n: tuple[float, ...] = ()


@dataclass(frozen=True)
class ScanState:
    """The simulated scan on the internal time grid."""

    t_s: FloatArray
    s_mm: FloatArray
    v_mm_s: FloatArray
    z_probe_mm: FloatArray
    indentation_mm: FloatArray
    force_sensor_n: FloatArray
    """(n, 3) force on the probe in the sensor frame (x lateral, y cranial, z into the patient) [N]."""
    torque_sensor_nm: FloatArray
    surface_mm: FloatArray
    slope: FloatArray


def motion_profile(protocol: ScanProtocol, length_mm: float, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Position [mm] and speed [mm/s] along the spine for a trapezoidal profile with hold phases."""
    v, a = protocol.speed_mm_s, protocol.accel_mm_s2
    ramp_s = v / a
    ramp_mm = 0.5 * a * ramp_s**2
    if 2 * ramp_mm > length_mm:  # too short to reach speed: a triangular profile
        ramp_s = float(np.sqrt(length_mm / a))
        v = a * ramp_s
        ramp_mm = length_mm / 2
    cruise_s = (length_mm - 2 * ramp_mm) / v
    total_s = protocol.settle_s + 2 * ramp_s + cruise_s + protocol.hold_end_s
    t = np.arange(0.0, total_s, dt_s)
    tm = t - protocol.settle_s
    speed = np.clip(np.minimum(a * tm, np.minimum(v, a * (2 * ramp_s + cruise_s - tm))), 0.0, None)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt_s)])
    return np.minimum(s, length_mm), speed


def _trapezoid(distance_mm: float, v: float, a: float, dt_s: float) -> FloatArray:
    """Speed samples [mm/s] of one trapezoidal (or triangular) move over `distance_mm` (> 0)."""
    ramp_s = v / a
    ramp_mm = 0.5 * a * ramp_s**2
    if 2 * ramp_mm > distance_mm:
        ramp_s = float(np.sqrt(distance_mm / a))
        v = a * ramp_s
        ramp_mm = distance_mm / 2
    total_s = 2 * ramp_s + (distance_mm - 2 * ramp_mm) / v
    t = np.arange(0.0, total_s, dt_s)
    return np.asarray(np.clip(np.minimum(a * t, np.minimum(v, a * (total_s - t))), 0.0, None))


def event_profile(protocol: ScanProtocol, length_mm: float, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Position [mm, from the start] and signed speed [mm/s] of a scan with pauses and small reversals: a
    trapezoidal move to each event, a stand or a move back and on, then on to `length_mm`; hold phases at
    both ends. The position is the integral of the speed, so it is exact for whatever the moves are."""
    v, a = protocol.speed_mm_s, protocol.accel_mm_s2
    events = sorted(
        [(p, "pause", d) for p, d in protocol.pauses if 0.0 < p < length_mm]
        + [(p, "reverse", b) for p, b in protocol.reversals if 0.0 < p < length_mm]
    )
    pieces: list[FloatArray] = [np.zeros(round(protocol.settle_s / dt_s))]
    at = 0.0
    for position, kind, amount in events:
        if position > at:
            pieces.append(_trapezoid(position - at, v, a, dt_s))
            at = position
        if kind == "pause":
            pieces.append(np.zeros(max(1, round(amount / dt_s))))
        elif amount > 0:
            back = min(amount, at)
            pieces.append(-_trapezoid(back, v, a, dt_s))
            pieces.append(np.zeros(max(1, round(0.2 / dt_s))))  # the controller turns round
            at -= back
    if length_mm > at:
        pieces.append(_trapezoid(length_mm - at, v, a, dt_s))
    pieces.append(np.zeros(round(protocol.hold_end_s / dt_s)))
    speed = np.concatenate(pieces)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt_s)])
    return s, speed


def surface_height(
    subject: Subject, s_grid: FloatArray, compression_mm: float, footprint_mm: float
) -> FloatArray:
    """Back surface height [mm] on `s_grid`, averaged over the probe footprint along the spine."""
    h = subject.lordosis_height_mm(s_grid) + subject.surface_relief_mm(s_grid, compression_mm)
    ds = float(s_grid[1] - s_grid[0])
    width = max(1, round(footprint_mm / ds))
    padded = np.pad(h, (width, width), mode="edge")
    return np.asarray(np.convolve(padded, np.ones(width) / width, mode="same")[width:-width])


def simulate_scan(
    subject: Subject,
    protocol: ScanProtocol,
    contact: ContactModel | None = None,
    motion: Motion | None = None,
    dt_s: float = 1e-3,
    rng: np.random.Generator | None = None,
    surface: SurfaceFunction | None = None,
) -> ScanState:
    """Integrate the scan (explicit Euler at `dt_s`) and return the true state and sensor-frame wrench.

    `rng` draws the skin roughness and the initial shear; without it both are zero (a noiseless scan).
    `surface` replaces the surface along the spine (lordosis and bony relief) for other paths, such as a
    lateral sweep; the path then starts at 0 and runs `protocol.length_mm`.
    """
    contact = contact or ContactModel()
    motion = motion or Motion()
    start = protocol.start_mm
    length = protocol.length_mm or (subject.span_mm - start)
    if protocol.pauses or protocol.reversals:
        s, v = event_profile(protocol, length, dt_s)
    else:
        s, v = motion_profile(protocol, length, dt_s)
    if start:
        s = s + start
    t = np.arange(len(s), dtype=np.float64) * dt_s
    k = subject.tissue_stiffness_n_mm
    k2 = contact.stiffening_n_mm2
    f_set = protocol.force_setpoint_n
    static_indent = (-k + np.sqrt(k * k + 4 * k2 * f_set)) / (2 * k2)
    grid = np.arange(-20.0, length + 20.0, 0.25) + start
    height = (
        surface_height(subject, grid, static_indent, contact.footprint_mm)
        if surface is None
        else surface(grid, static_indent)
    )
    initial_shear = 0.0
    if rng is not None:
        rough = np.convolve(rng.standard_normal(len(grid) + 48), np.hanning(49), mode="valid")[: len(grid)]
        height = height + contact.roughness_mm * rough / max(float(rough.std()), 1e-9)
        initial_shear = contact.initial_shear_n * (f_set / 10.0) * float(rng.uniform(-1.0, 1.0))
    h = np.interp(s, grid, height)
    slope = np.interp(s, grid, np.gradient(height, grid))
    h = h + _motion_displacement(t, motion)
    if contact.breathing_mm > 0.0:
        h = h + breathing_displacement(t, contact.breathing_mm, contact.breathing_hz, rng)
    gain = 2 * np.pi * contact.bandwidth_hz / (k + 2 * k2 * static_indent)
    n = len(t)
    z = np.empty(n)
    delta = np.empty(n)
    f_n = np.empty(n)
    z[0] = h[0] - static_indent
    prev_delta = static_indent
    lag = max(0, round(contact.lag_s / dt_s))
    k_c = contact.path_stiffness_n_mm
    z_ref = np.zeros(n)
    if k_c > 0.0:
        # the planned path: a straight line between the skin heights at the start and the end of the travel
        s_lo, s_hi = float(s.min()), float(s.max())
        h_lo, h_hi = (float(np.interp(x, grid, height)) for x in (s_lo, s_hi))
        z_ref = h_lo + (h_hi - h_lo) * (s - s_lo) / max(s_hi - s_lo, 1e-9) - static_indent
    for i in range(n):
        d = max(0.0, h[i] - z[i])
        rate = (d - prev_delta) / dt_s if i else 0.0
        f = contact.reaction_n(k, d, rate)
        delta[i], f_n[i], prev_delta = d, f, d
        if i + 1 < n:
            seen = f if lag == 0 else (f_n[i - lag] if i >= lag else f_set)
            if k_c > 0.0:
                z[i + 1] = z[i] - gain * (f_set - seen + k_c * (z[i] - z_ref[i])) * dt_s
            else:
                z[i + 1] = z[i] - gain * (f_set - seen) * dt_s
    # the reaction is normal to the surface; the probe axis stands at the surface slope minus its tilt
    theta = np.arctan(slope) - np.deg2rad(contact.tilt_deg)
    tangential = -f_n * np.sin(theta)
    normal = f_n * np.cos(theta)
    shear = _shear(v, f_n, contact, dt_s, initial_shear) + _motion_shear(t, motion)
    if contact.stick_slip > 0.0:
        shear = shear + _stick_slip(v, f_n, contact, dt_s, rng)
    accel_m_s2 = np.gradient(v, dt_s) * 1e-3
    inertia = -contact.probe_mass_kg * accel_m_s2
    fy = tangential + shear + inertia
    force = np.c_[np.zeros(n), fy, -normal]
    torque = np.c_[-contact.lever_m * fy, np.zeros(n), np.zeros(n)]
    return ScanState(t, s, v, z, delta, force, torque, h, slope)


def _shear(v: FloatArray, f_n: FloatArray, contact: ContactModel, dt_s: float, initial: float) -> FloatArray:
    """Viscoelastic friction: first order towards −μ F_n while moving, back to zero at rest."""
    target = -contact.friction_target_n(f_n, v)
    alpha = dt_s / contact.shear_time_s
    out = np.empty_like(target)
    state = initial
    for i, goal in enumerate(target):
        state += alpha * (goal - state)
        out[i] = state
    return out


def breathing_displacement(
    t_s: FloatArray, peak_to_peak_mm: float, rate_hz: float, rng: np.random.Generator | None
) -> FloatArray:
    """Respiratory displacement of the back surface along the probe axis [mm] at times `t_s` [s].

    A raised cosine (the n = 1 case of Lujan et al. 1999, "A method for incorporating organ motion due to
    breathing into 3D dose calculations", Med. Phys. 26:715–720) of `peak_to_peak_mm` at `rate_hz`, from 0
    at full exhalation. With `rng`, a random starting phase and breath-to-breath variation: the rate by
    ~10 % and the depth by ~20 % (std), smooth over about one breath (resting adults' breath duration and
    tidal volume vary by 10–30 % from breath to breath; Tobin et al. 1983, "Breathing patterns. 1. Normal
    subjects", Chest 84:202–205). Without `rng`, a regular cosine starting at exhalation.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if peak_to_peak_mm <= 0.0 or t.size == 0:
        return np.zeros_like(t)
    phase0, rate, depth = 0.0, np.full_like(t, rate_hz), np.ones_like(t)
    if rng is not None:
        phase0 = float(rng.uniform(0.0, 2.0 * np.pi))
        period = 1.0 / rate_hz
        knots = np.arange(t[0] - period, t[-1] + 2.0 * period, 0.5 * period)
        kernel = np.hanning(5)
        for target, cv in ((rate, 0.10), (depth, 0.20)):
            noise = np.convolve(rng.standard_normal(knots.size + 4), kernel, mode="valid")
            noise /= max(float(noise.std()), 1e-9)
            target *= np.clip(1.0 + cv * np.interp(t, knots, noise), 0.5, 1.5)
    dt = np.diff(t, prepend=t[0])
    phase = phase0 + 2.0 * np.pi * np.cumsum(rate * dt)
    return np.asarray(0.5 * peak_to_peak_mm * depth * (1.0 - np.cos(phase)))


def _stick_slip(
    v: FloatArray, f_n: FloatArray, contact: ContactModel, dt_s: float, rng: np.random.Generator | None
) -> FloatArray:
    """Stick-slip at the skin [N, along y]: while the probe moves, the stuck skin loads elastically by
    `skin_shear_stiffness_n_mm` per mm travelled until the load exceeds the static excess
    `stick_slip · friction · F_n` (each cycle's limit ±30 %, drawn from `rng` when given), then it slips back
    to the kinetic level; it points against the motion, and a reversal unloads it."""
    out = np.zeros_like(v)
    k_t = contact.skin_shear_stiffness_n_mm
    excess, direction, scale = 0.0, 0.0, 1.0
    for i in range(len(v)):
        speed = float(v[i])
        if abs(speed) > 1e-6:
            d = 1.0 if speed > 0.0 else -1.0
            if d != direction:
                excess, direction = 0.0, d
            excess += k_t * abs(speed) * dt_s
            if excess >= contact.stick_slip * contact.friction * float(f_n[i]) * scale:
                excess = 0.0
                scale = float(rng.uniform(0.7, 1.3)) if rng is not None else 1.0
        out[i] = -direction * excess
    return out


def _pulses(
    t: FloatArray, times: tuple[float, ...], durations: tuple[float, ...], amplitudes: tuple[float, ...]
) -> FloatArray:
    out = np.zeros_like(t)
    for t0, dur, amp in zip(times, durations, amplitudes, strict=True):
        u = (t - t0) / dur
        inside = (u >= 0) & (u <= 1)
        out[inside] += amp * np.sin(np.pi * u[inside]) ** 2
    return out


def _motion_displacement(t: FloatArray, motion: Motion) -> FloatArray:
    return _pulses(t, motion.times_s, motion.durations_s, motion.amplitudes_mm)


def _motion_shear(t: FloatArray, motion: Motion) -> FloatArray:
    return _pulses(t, motion.times_s, motion.durations_s, motion.shear_n or (0.0,) * len(motion.times_s))

"""The force signal: the tangential (along-spine) contact force, filtered, normalised, on the spatial grid.

Pipeline (the paper's): take the force component along the scan direction; remove the drift (start/stop
friction build-up, thermal drift) by subtracting a 2nd-order Butterworth low-pass; low-pass the result;
resample on the grid; normalise to [0, 1]. The filters and their semantics (cut-off, zero-phase or causal,
time or space domain, normalised cut-offs) are those of `signals.filters`, shared with the ultrasound
signal. `domain='time'` filters over the whole recording on a uniform time base (so start and stop
transients are part of the drift the first stage removes); `ForceFilterConfig` gives the cut-offs.

Gaps: missing or non-finite wrench samples are interpolated on the uniform time base before filtering
(never NaN into a filter); holes up to `max_bridge_s` count as bridged, longer ones are masked on the grid
after filtering (NaN in `values`, False in `valid`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from ..checks import check_option
from ..errors import ConfigError, SignalError
from ..io.session import PoseTrack, Session, WrenchTrack
from ..paper import AUTHORS_FORCE_FILTER, AUTHORS_PAIRING_RATE_HZ, FORCE_FILTER
from .contact import SteadyContact, SteadyContactConfig, steady_contact
from .convention import (
    ConventionChoice,
    ConventionConfig,
    ConventionDecision,
    Evidence,
    decide,
    declared_in_metadata,
    friction_evidence,
    lag_evidence,
)
from .filters import FilterDomain, band_filter, check_filter_settings, cutoff_unit
from .grid import SpatialGrid, SpineAxis, fit_spine_axis, make_grid, position_along_mm, resample

FloatArray = npt.NDArray[np.float64]
Int64Array = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_IDENTITY_XYZW = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ForceFilterConfig:
    """How the force signal is filtered. Presets: `paper`, `paper-causal`, `authors-code`, `spatial`.

    `drift_cutoff` and `lowpass_cutoff` are in Hz for `domain='time'` and in cycles/mm for
    `domain='space'`; with `normalised=True` they are fractions of a Nyquist frequency (`butter`'s Wn):
    for 'time', of the wrench's own (uniformly resampled) rate, so Wn = 0.05 at 500 Hz is 12.5 Hz; for
    'space', of an equally spaced position grid with as many points as the recording has samples at
    `pairing_rate_hz` (the wrench's own sample count when None), i.e. step = scanned range / (n − 1).
    """

    name: str = "paper"
    domain: FilterDomain = "time"
    drift_cutoff: float = FORCE_FILTER.drift_cutoff
    """Cut-off of the low-pass whose output is subtracted as drift [Hz | cycles/mm | × Nyquist]."""
    lowpass_cutoff: float = FORCE_FILTER.lowpass_cutoff
    """Cut-off of the smoothing low-pass [Hz | cycles/mm | × Nyquist]."""
    order: int = FORCE_FILTER.order
    zero_phase: bool = True
    """True: `sosfiltfilt` (offline, no shift, −6 dB at the cut-off); False: causal `sosfilt` (−3 dB, lag)."""
    normalised: bool = False
    pairing_rate_hz: float | None = None
    """For normalised spatial cut-offs: the rate [Hz] whose sample count sets the grid the Wn refer to."""
    max_bridge_s: float = 0.5
    """Wrench holes up to this long [s] are bridged by interpolation; longer ones are masked."""
    selection_band_mm: tuple[float, float] = (15.0, 80.0)
    """Spatial band [mm, wavelengths] in which force components are compared when the frame is in doubt,
    and in which the force convention's lag evidence is measured."""
    robust: bool = True
    """True: single spikes removed, the transients outside the steady-contact phase held at the phase's
    end values before filtering, normalisation by the `percentiles` of the steady phase, clipped to [0, 1].
    False: min-max normalisation over the whole grid, nothing removed (what the paper's text describes)."""
    percentiles: tuple[float, float] = (1.0, 99.0)
    """Robust normalisation: these percentiles [%] of the filtered force over the steady phase map to 0, 1."""
    despike_sigma: float | None = 5.0
    """Robust: a sample further than this many robust standard deviations (1.4826 × MAD) from the median of
    its `despike_window_s` neighbourhood is a spike and replaced by that median; None: no despiking."""
    despike_window_s: float = 0.1
    """Window [s] of the spike detector (at least 5 samples)."""
    steady: SteadyContactConfig = field(default_factory=SteadyContactConfig)
    """How the steady-contact phase is found (`signals.contact`)."""
    note: str = ""

    PRESETS: ClassVar[tuple[str, ...]] = ("paper", "paper-causal", "authors-code", "spatial")

    def __post_init__(self) -> None:
        check_filter_settings(
            "force",
            self.domain,
            self.normalised,
            self.order,
            drift_cutoff=self.drift_cutoff,
            lowpass_cutoff=self.lowpass_cutoff,
        )
        lo, hi = self.percentiles
        if not 0.0 <= lo < hi <= 100.0:
            raise ConfigError(f"force percentiles must be 0 <= low < high <= 100, got {lo}, {hi}")
        if self.despike_sigma is not None and not self.despike_sigma > 0:
            raise ConfigError(f"force despike_sigma must be positive or None, got {self.despike_sigma!r}")
        if not self.despike_window_s > 0:
            raise ConfigError(f"force despike_window_s must be positive, got {self.despike_window_s!r}")

    @property
    def cutoff_unit(self) -> str:
        return cutoff_unit(self.domain, self.normalised)

    @classmethod
    def preset(cls, name: str) -> ForceFilterConfig:
        """A named preset (see the module docstring and each preset's `note`)."""
        check_option("force filter preset", name, cls.PRESETS)
        if name == "paper":
            return cls(
                name="paper",
                note="Paper: drift = 2nd-order Butterworth low-pass 0.05 Hz, subtracted; low-pass 0.3 Hz; "
                "applied zero-phase offline (the paper does not say; a causal filter would shift the force "
                "by ~0.75 s, a speed-dependent distance along the spine).",
            )
        if name == "paper-causal":
            return cls(
                name="paper-causal",
                zero_phase=False,
                note="The paper's cut-offs applied causally (sosfilt), as an online system would.",
            )
        if name == "authors-code":
            return cls(
                name="authors-code",
                domain="space",
                drift_cutoff=AUTHORS_FORCE_FILTER.drift_cutoff,
                lowpass_cutoff=AUTHORS_FORCE_FILTER.lowpass_cutoff,
                order=AUTHORS_FORCE_FILTER.order,
                normalised=AUTHORS_FORCE_FILTER.normalised,
                pairing_rate_hz=AUTHORS_PAIRING_RATE_HZ,
                note="mariatirindelli/FacetJointNavigation: force paired with the 30 fps image stream, "
                "interpolated on an equally spaced position grid with as many points as samples, then "
                "butter(2, Wn) + filtfilt with Wn = 0.01 (drift, subtracted) and 0.05 (smoothing) of that "
                "grid's Nyquist.",
            )
        return cls(
            name="spatial",
            domain="space",
            drift_cutoff=1.0 / 150.0,
            lowpass_cutoff=1.0 / 15.0,
            note="Cut-offs fixed along the spine, so speed does not move them: levels are 30-45 mm "
            "apart (1/45-1/30 cycles/mm); the 1/150 cycles/mm drift high-pass keeps >= 0.99 of the "
            "level fundamental, the 1/15 cycles/mm low-pass >= 0.94 of it and some of the "
            "spinous-process flank shape (15-22 mm extents) while removing what is shorter.",
        )

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["selection_band_mm"] = list(self.selection_band_mm)
        out["percentiles"] = list(self.percentiles)
        out["steady"] = self.steady.to_dict() | {
            "speed_band": list(self.steady.speed_band),
            "normal_band": list(self.steady.normal_band),
        }
        out["cutoff_unit"] = self.cutoff_unit
        return out


@dataclass(frozen=True, eq=False)
class ForceSignal:
    """The force signal on a grid.

    `values` in [0, 1] (NaN where masked), `filtered_n` before normalisation [N], `raw_n` the unfiltered
    tangential force [N], `valid` False over long wrench gaps, `bridged_fraction` the fraction of grid cells
    whose force was interpolated over a short gap, `config` the filter config plus the cut-offs that ran.
    """

    grid: SpatialGrid
    values: FloatArray
    raw_n: FloatArray
    filtered_n: FloatArray
    valid: BoolArray
    config: dict[str, Any]
    description: str
    bridged_fraction: float
    axis: SpineAxis
    convention: ConventionDecision | None = None
    """How the sign of the along-travel force was decided (`signals.convention`)."""
    warnings: list[str] = field(default_factory=list)


# ------------------------------------------------------------------------------------ tangential force


def _orientation_known(pose: PoseTrack | None) -> bool:
    if pose is None or len(pose) < 1:
        return False
    q = pose.orientation_xyzw
    ok = np.all(np.isfinite(q), axis=1)
    if not np.any(ok):
        return False
    # readers write the identity for recordings without orientation (probe z up is not a scan pose)
    return not bool(np.all(q[ok] == _IDENTITY_XYZW))


def _quat_mul(p: FloatArray, q: FloatArray) -> FloatArray:
    """Hamilton products p ⊗ q of quaternions (x, y, z, w), row by row."""
    px, py, pz, pw = np.moveaxis(p, -1, 0)
    qx, qy, qz, qw = np.moveaxis(q, -1, 0)
    return np.stack(
        (
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
            pw * qw - px * qx - py * qy - pz * qz,
        ),
        axis=-1,
    )


def _matrices(q: FloatArray) -> FloatArray:
    """Rotation matrices (n, 3, 3) of unit quaternions (x, y, z, w)."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)), axis=-1),
            np.stack((2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)), axis=-1),
            np.stack((2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)), axis=-1),
        ),
        axis=-2,
    )


def _rotations_at(pose: PoseTrack, t_ns: Int64Array) -> FloatArray:
    """The probe's rotation matrices (n, 3, 3, probe → base) at `t_ns` [ns]: the pose orientations
    interpolated by slerp along the shortest arc (as `scipy.spatial.transform.Slerp`), held at the ends.
    numpy only: scipy.spatial takes ~0.25 s to import."""
    q = pose.orientation_xyzw
    ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(np.nan_to_num(q), axis=1) > 1e-9)
    t_pose, index = np.unique(pose.t_ns[ok], return_index=True)
    quats = q[ok][index].astype(np.float64)
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    if len(t_pose) == 1:
        return np.repeat(_matrices(quats), len(t_ns), axis=0)
    ref = t_pose[0]
    xp = (t_pose - ref).astype(np.float64) * 1e-9
    x = np.clip((t_ns - ref).astype(np.float64) * 1e-9, xp[0], xp[-1])
    k = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 2)
    alpha = (x - xp[k]) / (xp[k + 1] - xp[k])
    start = quats[k]
    conj = start * np.array([-1.0, -1.0, -1.0, 1.0])
    delta = _quat_mul(conj, quats[k + 1])
    delta[delta[:, 3] < 0] *= -1.0  # the shortest arc
    sin_half = np.linalg.norm(delta[:, :3], axis=1)
    half = np.arctan2(sin_half, delta[:, 3])  # half the relative angle, in [0, pi/2]
    axis_ = np.divide(
        delta[:, :3], sin_half[:, None], out=np.zeros_like(delta[:, :3]), where=sin_half[:, None] > 0
    )
    step = np.concatenate((axis_ * np.sin(alpha * half)[:, None], np.cos(alpha * half)[:, None]), axis=1)
    return _matrices(_quat_mul(start, step))


def _apply(rotations: FloatArray, vectors: FloatArray) -> FloatArray:
    """Each rotation matrix (n, 3, 3) applied to its vector (n, 3), or all of them to one vector (3,)."""
    if vectors.ndim == 1:
        return rotations @ vectors
    return np.asarray(np.einsum("nij,nj->ni", rotations, vectors), dtype=np.float64)


def _band_rms(s_mm: FloatArray, values: FloatArray, band_mm: tuple[float, float]) -> float:
    """RMS [N] of `values` (sampled at positions `s_mm`) within the band of wavelengths `band_mm`."""
    ok = np.isfinite(s_mm) & np.isfinite(values)
    if int(ok.sum()) < 3:
        return 0.0
    try:
        grid = make_grid(s_mm[ok], 1.0)
    except SignalError:
        return float(np.std(values[ok]))
    x = resample(s_mm[ok], values[ok], grid)
    x = np.where(np.isfinite(x), x, np.nanmean(x))
    short, long = sorted(band_mm)
    return float(np.sqrt(np.mean(band_filter(x - x.mean(), 1.0 / long, 1.0 / short, 1.0) ** 2)))


def _rz(yaw_deg: float) -> FloatArray:
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tangential_component(
    source: Session | WrenchTrack,
    axis: SpineAxis,
    pose: PoseTrack | None = None,
    *,
    sensor_yaw_deg: float | None = None,
    band_mm: tuple[float, float] = (15.0, 80.0),
) -> tuple[Int64Array, FloatArray, str]:
    """The force along the scan direction [N] at the wrench times [ns], and how it was obtained.

    With probe orientation: the sensor-frame force is rotated into the probe frame by the sensor's mounting
    yaw about the probe z axis (`sensor_yaw_deg`; None: assume 0 and check), then into the base frame by
    the pose orientation (slerp at each wrench time), and projected on `axis.direction`. The sign is that
    of the simulator (spinefuse.sim.dynamics): the force the tissue exerts on the probe, positive cranially
    (towards the end of the scan); over a spinous process it is negative on the caudal flank, crosses zero
    at the apex and positive on the cranial flank.

    Check (only when `sensor_yaw_deg` is None): the base-frame force must be plausible for a transverse
    sweep: the mean (contact) force roughly normal to the axis, and more force in the spatial band
    `band_mm` along the axis than across it. When the check fails, or when the pose has no orientation
    (absent, or all identity as readers write for recordings without it), the sensor axis (x or y) with
    the larger RMS in that band is used instead, with its sign as the sensor reports it (or from the pose,
    where it maps onto the axis). The returned description says which.
    """
    wrench = source.wrench if isinstance(source, Session) else source
    if pose is None and isinstance(source, Session):
        pose = source.pose
    if wrench is None or len(wrench) == 0:
        raise SignalError("no wrench: the force signal needs the force/torque stream")
    if pose is None:
        raise SignalError("no probe pose: the tangential force needs positions along the scan")
    t_ns = wrench.t_ns
    force = np.asarray(wrench.force_n, dtype=np.float64)
    ok = np.all(np.isfinite(force), axis=1)
    if int(ok.sum()) < 2:
        raise SignalError(f"the wrench has {int(ok.sum())} finite force sample(s)")
    s_mm = position_along_mm(axis, pose, t_ns)
    frame = wrench.frame_id or "the sensor frame"
    out = np.full(len(t_ns), np.nan)
    reason = "the pose carries no orientation"
    rotations: FloatArray | None = None
    if _orientation_known(pose):
        rotations = _rotations_at(pose, t_ns[ok])
        yaw = 0.0 if sensor_yaw_deg is None else float(sensor_yaw_deg)
        base = _apply(rotations, force[ok] @ _rz(yaw).T)
        along = base @ axis.direction
        desc = (
            f"force along the spine axis: {frame} force rotated by a {yaw:g} deg mounting yaw and the pose "
            "orientation (slerp) into the base frame, projected on the axis"
        )
        if sensor_yaw_deg is not None:
            out[ok] = along
            return t_ns, out, desc + " (mounting yaw given)"
        normal = base.mean(axis=0)
        normal_dir = normal / max(float(np.linalg.norm(normal)), 1e-12)
        tilt = abs(float(normal_dir @ axis.direction))
        across_dir = np.cross(normal_dir, axis.direction)
        across_dir /= max(float(np.linalg.norm(across_dir)), 1e-12)
        rms_along = _band_rms(s_mm[ok], along, band_mm)
        rms_across = _band_rms(s_mm[ok], base @ across_dir, band_mm)
        check = f"band RMS along {rms_along:.3g} N, across {rms_across:.3g} N; mean force·axis {tilt:.2f}"
        if tilt <= 0.5 and rms_along >= rms_across:
            out[ok] = along
            return t_ns, out, f"{desc} ({check})"
        reason = f"the pose-rotated force is implausible for a transverse sweep ({check})"
    rms = [_band_rms(s_mm[ok], force[ok, k], band_mm) for k in (0, 1)]
    k = int(np.argmax(rms))
    sign, sign_from = 1.0, "as the sensor reports it"
    if rotations is not None:
        mapped = float(np.mean(_apply(rotations, np.eye(3)[k]) @ axis.direction))
        if abs(mapped) > 0.5:
            sign, sign_from = float(np.sign(mapped)), "from the pose"
    out[ok] = sign * force[ok, k]
    name = "xy"[k]
    desc = (
        f"force along sensor {name} of {frame} (fallback: {reason}); band RMS x {rms[0]:.3g} N, "
        f"y {rms[1]:.3g} N in {band_mm[0]:g}-{band_mm[1]:g} mm; sign {sign_from}"
    )
    return t_ns, out, desc


# ---------------------------------------------------------------------------------------- force signal


def _uniform(
    t_ns: Int64Array, x: FloatArray, max_bridge_s: float
) -> tuple[Int64Array, FloatArray, BoolArray, BoolArray, float]:
    """`x` on a uniform time base at the median sample period over the wrench's span: interpolated values,
    masks of samples in holes bridged (≤ `max_bridge_s`) and in longer holes, and the rate [Hz]."""
    finite = np.isfinite(x)
    tf, xf = t_ns[finite], x[finite]
    dt_ns = int(np.median(np.diff(t_ns))) if len(t_ns) > 1 else 0
    if dt_ns <= 0:
        raise SignalError("wrench time stamps do not advance")
    start, stop = int(t_ns[0]), int(t_ns[-1])
    t_u = start + dt_ns * np.arange((stop - start) // dt_ns + 1, dtype=np.int64)
    values = np.interp((t_u - start).astype(np.float64), (tf - start).astype(np.float64), xf)
    # the hole a uniform sample sits in: the span between the finite samples around it
    j = np.searchsorted(tf, t_u, side="right")
    prev = np.where(j > 0, tf[np.clip(j - 1, 0, len(tf) - 1)], start - dt_ns)
    nxt = np.where(j < len(tf), tf[np.clip(j, 0, len(tf) - 1)], stop + dt_ns)
    hole_ns = nxt - prev
    in_hole = hole_ns > 2 * dt_ns
    long_hole = hole_ns > max_bridge_s * 1e9
    return t_u, values, in_hole & ~long_hole, in_hole & long_hole, 1e9 / dt_ns


def _cruise_speed_mm_s(axis: SpineAxis, pose: PoseTrack) -> float:
    """Mean speed [mm/s] over the middle 90% of the scanned range."""
    s = position_along_mm(axis, pose, pose.t_ns)
    ok = np.isfinite(s)
    s, t = s[ok], pose.t_ns[ok]
    lo, hi = np.nanmin(s), np.nanmax(s)
    a = int(np.argmax(s > lo + 0.05 * (hi - lo)))
    b = len(s) - 1 - int(np.argmax(s[::-1] < lo + 0.95 * (hi - lo)))
    duration = (int(t[b]) - int(t[a])) * 1e-9
    return float((s[b] - s[a]) / duration) if duration > 0 else float("nan")


def _effective_cutoffs(
    config: ForceFilterConfig,
    rate: float,
    grid: SpatialGrid,
    n_wrench: int,
    duration_s: float,
    span_mm: float,
    speed_mm_s: float,
) -> tuple[float, float, dict[str, Any]]:
    """The drift and low-pass cut-offs that run, in the filter's unit (Hz for 'time', cycles/mm for
    'space'), and a record of them in both units (converted at the cruise speed)."""
    if config.domain == "time":
        nyquist = rate / 2.0
        drift_hz = config.drift_cutoff * nyquist if config.normalised else config.drift_cutoff
        low_hz = config.lowpass_cutoff * nyquist if config.normalised else config.lowpass_cutoff
        drift_mm, low_mm = drift_hz / speed_mm_s, low_hz / speed_mm_s
        drift, low, filter_rate, unit = drift_hz, low_hz, rate, "Hz"
    else:
        if config.normalised:
            n_ref = round(duration_s * config.pairing_rate_hz) + 1 if config.pairing_rate_hz else n_wrench
            ref_step = span_mm / max(n_ref - 1, 1)
            drift_mm = config.drift_cutoff * 0.5 / ref_step
            low_mm = config.lowpass_cutoff * 0.5 / ref_step
        else:
            drift_mm, low_mm = config.drift_cutoff, config.lowpass_cutoff
        drift_hz, low_hz = drift_mm * speed_mm_s, low_mm * speed_mm_s
        drift, low, filter_rate, unit = drift_mm, low_mm, 1.0 / grid.step_mm, "samples/mm"
    record: dict[str, Any] = {
        "filter_rate": filter_rate,
        "filter_rate_unit": unit,
        "drift_cutoff_hz": drift_hz,
        "lowpass_cutoff_hz": low_hz,
        "drift_cutoff_cycles_per_mm": drift_mm,
        "lowpass_cutoff_cycles_per_mm": low_mm,
        "cruise_speed_mm_s": speed_mm_s,
    }
    return drift, low, record


def _normalise(x: FloatArray, valid: BoolArray) -> tuple[FloatArray, str | None]:
    """Min-max over the valid cells (the non-robust normalisation)."""
    out = np.full(len(x), np.nan)
    lo, hi = float(np.min(x[valid])), float(np.max(x[valid]))
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        out[valid] = 0.0
        return out, "the filtered force is constant over the grid; normalised to 0"
    out[valid] = (x[valid] - lo) / (hi - lo)
    return out, None


def robust_normalise(
    x: FloatArray, valid: BoolArray, steady: BoolArray, percentiles: tuple[float, float]
) -> tuple[FloatArray, dict[str, Any], str | None]:
    """`x` scaled so that its `percentiles` [%] over the valid steady cells (all valid cells when none is
    steady) map to 0 and 1, clipped to [0, 1]; with a record of the scale [N] and the clipped fraction."""
    out = np.full(len(x), np.nan)
    basis = valid & steady if np.any(valid & steady) else valid
    lo, hi = (float(v) for v in np.percentile(x[basis], percentiles))
    record: dict[str, Any] = {"low_n": lo, "high_n": hi, "cells": int(basis.sum())}
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        out[valid] = 0.0
        record["clipped_fraction"] = 0.0
        return out, record, "the filtered force is constant over the steady phase; normalised to 0"
    scaled = (x[valid] - lo) / (hi - lo)
    record["clipped_fraction"] = float(np.mean((scaled < 0.0) | (scaled > 1.0)))
    out[valid] = np.clip(scaled, 0.0, 1.0)
    return out, record, None


def running_median(x: FloatArray, window: int) -> FloatArray:
    """Median over `window` (odd) samples centred on each sample, the ends extended by their edge value:
    `scipy.ndimage.median_filter(x, size=window, mode='nearest')` (the same numbers: a median of an odd
    count is one of the samples), in numpy, in chunks of 4096 samples."""
    half = window // 2
    padded = np.pad(np.asarray(x, dtype=np.float64), half, mode="edge")
    views = np.lib.stride_tricks.sliding_window_view(padded, window)
    out = np.empty(len(x))
    for start in range(0, len(x), 4096):
        out[start : start + 4096] = np.median(views[start : start + 4096], axis=1)
    return out


def despike(x: FloatArray, window: int, sigma: float) -> tuple[FloatArray, int]:
    """Hampel filter: samples further than `sigma` robust standard deviations (1.4826 × the median
    absolute deviation of the whole signal from its running median over `window` samples) from that
    running median are replaced by it. Returns the cleaned signal and how many samples were replaced."""
    window = max(5, window | 1)
    if len(x) < window:
        return x.copy(), 0
    med = running_median(x, window)
    resid = x - med
    scale = 1.4826 * float(np.median(np.abs(resid - np.median(resid))))
    if scale <= 0:
        return x.copy(), 0
    spikes = np.abs(resid) > sigma * scale
    return np.where(spikes, med, x), int(spikes.sum())


def hold_transients(x: FloatArray, t_ns: Int64Array, steady: SteadyContact, settle_s: float) -> FloatArray:
    """`x` with the samples before and after the steady phase replaced by the median of the first and
    last `settle_s` (at least 0.25 s) of the phase, so start and stop transients reach no filter."""
    if not steady.found or steady.start_ns is None or steady.stop_ns is None:
        return x.copy()
    out = x.copy()
    span_ns = round(max(settle_s, 0.25) * 1e9)
    head = steady.mask & (t_ns <= steady.start_ns + span_ns)
    tail = steady.mask & (t_ns >= steady.stop_ns - span_ns)
    out[t_ns < steady.start_ns] = float(np.median(x[head]))
    out[t_ns > steady.stop_ns] = float(np.median(x[tail]))
    return out


def _on_grid(s_u: FloatArray, x_u: FloatArray, grid: SpatialGrid) -> FloatArray:
    raw = resample(s_u, x_u, grid)
    finite = np.isfinite(raw)
    if int(finite.sum()) < 2:
        return raw
    return np.interp(grid.positions_mm, grid.positions_mm[finite], raw[finite])


def force_convention(
    t_u: Int64Array,
    along_u: FloatArray,
    normal_u: FloatArray,
    s_u: FloatArray,
    steady: SteadyContact,
    grid: SpatialGrid,
    band_mm: tuple[float, float],
    *,
    declared: ConventionChoice = "auto",
    metadata: dict[str, Any] | None = None,
    config: ConventionConfig | None = None,
) -> ConventionDecision:
    """The convention of the projected along-travel force `along_u` [N] (uniform time base `t_u`), from
    the friction and lag evidence (`signals.convention`) over the steady phase, and what was declared
    (`declared` other than 'auto' wins over the metadata's `sensor.force_convention`)."""
    config = config or ConventionConfig()
    friction = friction_evidence(along_u, normal_u, steady.mask, config)
    steady_grid = resample(s_u, steady.mask.astype(np.float64), grid) >= 0.5
    short, long = sorted(band_mm)
    along_g, normal_g = _on_grid(s_u, along_u, grid), _on_grid(s_u, normal_u, grid)
    lag: Evidence
    if grid.n >= 10 and np.all(np.isfinite(along_g)) and np.all(np.isfinite(normal_g)):
        rate = 1.0 / grid.step_mm
        band = [band_filter(v - np.mean(v), 1.0 / long, 1.0 / short, rate) for v in (along_g, normal_g)]
        lag = lag_evidence(band[0], band[1], steady_grid, config, step_mm=grid.step_mm)
    else:
        lag = lag_evidence(np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool), config)
    if declared != "auto":
        return decide((friction, lag), declared, "option")
    from_metadata = declared_in_metadata(metadata or {})
    return decide((friction, lag), from_metadata, "metadata" if from_metadata else None)


def metadata_sensor_yaw_deg(metadata: dict[str, Any]) -> float | None:
    """The sensor's mounting yaw about the probe axis [deg] that the metadata declares
    (`sensor.mounting_yaw_deg`), or None."""
    sensor = metadata.get("sensor")
    yaw = sensor.get("mounting_yaw_deg") if isinstance(sensor, dict) else None
    if yaw is None:
        return None
    if isinstance(yaw, bool) or not isinstance(yaw, int | float) or not np.isfinite(yaw):
        raise ConfigError(f"metadata sensor.mounting_yaw_deg must be a number [deg], got {yaw!r}")
    return float(yaw)


@dataclass(frozen=True, eq=False)
class _AlongTravel:
    """The projected along-travel force on a uniform time base, with what the signal needs besides."""

    t_w: Int64Array
    t_u: Int64Array
    x_u: FloatArray
    normal_u: FloatArray
    s_u: FloatArray
    bridged_u: BoolArray
    masked_u: BoolArray
    rate: float
    steady: SteadyContact
    description: str
    sensor_yaw_deg: float | None


def _along_travel(
    session: Session,
    pose: PoseTrack,
    wrench: WrenchTrack,
    axis: SpineAxis,
    config: ForceFilterConfig,
    sensor_yaw_deg: float | None,
) -> _AlongTravel:
    if sensor_yaw_deg is None:
        sensor_yaw_deg = metadata_sensor_yaw_deg(session.metadata)
    t_w, tangential, description = tangential_component(
        session, axis, pose, sensor_yaw_deg=sensor_yaw_deg, band_mm=config.selection_band_mm
    )
    force = np.asarray(wrench.force_n, dtype=np.float64)
    normal_w = np.sqrt(np.maximum(np.sum(force * force, axis=1) - tangential * tangential, 0.0))
    t_u, x_u, bridged_u, masked_u, rate = _uniform(t_w, tangential, config.max_bridge_s)
    _, normal_u, _, _, _ = _uniform(t_w, np.where(np.isfinite(tangential), normal_w, np.nan), np.inf)
    s_u = position_along_mm(axis, pose, t_u)
    steady = steady_contact(t_u, s_u, normal_u, config.steady)
    return _AlongTravel(
        t_w, t_u, x_u, normal_u, s_u, bridged_u, masked_u, rate, steady, description, sensor_yaw_deg
    )


def session_force_convention(
    session: Session,
    config: ForceFilterConfig | None = None,
    *,
    convention: ConventionChoice = "auto",
    sensor_yaw_deg: float | None = None,
    convention_config: ConventionConfig | None = None,
) -> ConventionDecision:
    """The force convention of `session` as `force_signal` decides it (on a 1 mm grid along the fitted
    spine axis), without making the signal: what `spinefuse inspect` shows."""
    config = config or ForceFilterConfig.preset("paper")
    pose, wrench = session.pose, session.wrench
    if pose is None or wrench is None:
        missing = "probe pose" if pose is None else "wrench stream"
        raise SignalError(f"{session.source}: no {missing}; the force convention needs pose and force")
    axis = fit_spine_axis(pose)
    grid = make_grid(position_along_mm(axis, pose, pose.t_ns))
    along = _along_travel(session, pose, wrench, axis, config, sensor_yaw_deg)
    return force_convention(
        along.t_u,
        along.x_u,
        along.normal_u,
        along.s_u,
        along.steady,
        grid,
        config.selection_band_mm,
        declared=convention,
        metadata=session.metadata,
        config=convention_config,
    )


def force_signal(
    session: Session,
    grid: SpatialGrid | None = None,
    config: ForceFilterConfig | None = None,
    axis: SpineAxis | None = None,
    *,
    sensor_yaw_deg: float | None = None,
    convention: ConventionChoice = "auto",
    convention_config: ConventionConfig | None = None,
) -> ForceSignal:
    """The force signal of `session` on `grid` (default: 1 mm over the scanned range) with `config`
    (default: the `paper` preset). `axis` defaults to `fit_spine_axis(session.pose)`; `sensor_yaw_deg`
    (default: the metadata's `sensor.mounting_yaw_deg`, if any) is passed to `tangential_component`.

    The projected along-travel force is brought to the reaction convention (`signals.convention`:
    `convention` 'auto' decides from the recording, unless its metadata declares one; 'reaction' or
    'applied' declares it) before filtering. With `config.robust`, spikes are removed, the transients
    outside the steady-contact phase are held, and normalisation uses the steady phase's percentiles
    (clipped to [0, 1]); otherwise min-max over the valid grid cells.
    """
    config = config or ForceFilterConfig.preset("paper")
    pose, wrench = session.pose, session.wrench
    if pose is None:
        raise SignalError(f"{session.source}: no probe pose; the force signal needs positions along the scan")
    if wrench is None:
        raise SignalError(f"{session.source}: no wrench stream; the force signal needs forces")
    axis = axis or fit_spine_axis(pose)
    if grid is None:
        grid = make_grid(position_along_mm(axis, pose, pose.t_ns))
    along = _along_travel(session, pose, wrench, axis, config, sensor_yaw_deg)
    t_w, t_u, x_u, normal_u, s_u, steady = (
        along.t_w,
        along.t_u,
        along.x_u,
        along.normal_u,
        along.s_u,
        along.steady,
    )
    bridged_u, masked_u, rate, description = along.bridged_u, along.masked_u, along.rate, along.description
    sensor_yaw_deg = along.sensor_yaw_deg
    decision = force_convention(
        t_u,
        x_u,
        normal_u,
        s_u,
        steady,
        grid,
        config.selection_band_mm,
        declared=convention,
        metadata=session.metadata,
        config=convention_config,
    )
    x_u = decision.sign * x_u
    raw = resample(s_u, x_u, grid)
    robust_record: dict[str, Any] = {"robust": config.robust, "steady": steady.to_dict()}
    if config.robust:
        spikes = 0
        if config.despike_sigma is not None:
            x_u, spikes = despike(x_u, round(config.despike_window_s * rate), config.despike_sigma)
        x_u = hold_transients(x_u, t_u, steady, config.steady.settle_s)
        robust_record["spikes_replaced"] = spikes
    valid = (resample(s_u, (~masked_u).astype(np.float64), grid) >= 0.5) & np.isfinite(raw)
    bridged = resample(s_u, bridged_u.astype(np.float64), grid) >= 0.5
    steady_grid = (resample(s_u, steady.mask.astype(np.float64), grid) >= 0.5) & valid
    if not np.any(valid):
        raise SignalError(f"{session.source}: no grid cell has valid force samples")
    speed = _cruise_speed_mm_s(axis, pose)
    duration_s = (int(t_w[-1]) - int(t_w[0])) * 1e-9
    drift, low, effective = _effective_cutoffs(config, rate, grid, len(t_w), duration_s, axis.span_mm, speed)
    if config.domain == "time":
        filtered_u = band_filter(x_u, drift, low, rate, order=config.order, zero_phase=config.zero_phase)
        filtered = resample(s_u, filtered_u, grid)
    else:
        on_grid = resample(s_u, x_u, grid)
        finite = np.isfinite(on_grid)
        x = np.interp(grid.positions_mm, grid.positions_mm[finite], on_grid[finite])
        filtered = band_filter(
            x, drift, low, 1.0 / grid.step_mm, order=config.order, zero_phase=config.zero_phase
        )
    valid &= np.isfinite(filtered)
    warnings = list(decision.warnings)
    if config.robust:
        values, scale, warning = robust_normalise(filtered, valid, steady_grid & valid, config.percentiles)
        robust_record["normalisation"] = {"method": "percentiles", "percentiles": list(config.percentiles)}
        robust_record["normalisation"] |= scale
        robust_record["steady_grid_fraction"] = float(np.mean(steady_grid))
        if not steady.found:
            warnings.append(
                "no steady-contact phase found (speed and normal force never steady long enough): the force "
                "was normalised over the whole scan"
            )
    else:
        values, warning = _normalise(filtered, valid)
        robust_record["normalisation"] = {"method": "min-max"}
    if warning:
        warnings.append(warning)
    masked = ~valid
    raw = np.where(valid, raw, np.nan)
    filtered = np.where(valid, filtered, np.nan)
    bridged_fraction = float(np.mean(bridged & valid))
    record = config.to_dict() | {
        "effective": effective,
        "grid": grid.to_dict(),
        "axis": axis.to_dict(),
        "sensor_yaw_deg": sensor_yaw_deg,
        "convention": decision.to_dict(),
        "ran": robust_record,
    }
    if config.robust:
        what = (
            f"robust: {robust_record['spikes_replaced']} spike(s) replaced, "
            + (
                f"{1.0 - steady.fraction:.0%} of the recording outside steady contact held"
                if steady.found
                else "no steady phase found"
            )
            + f", scaled by the {config.percentiles[0]:g}-{config.percentiles[1]:g} percentiles "
            f"and clipped ({robust_record['normalisation']['clipped_fraction']:.1%} of the grid)"
        )
    else:
        what = "min-max normalised"
    summary = (
        f"{description}; convention {decision.summary()}; filter '{config.name}' ({config.domain} domain, "
        f"{'zero-phase sosfiltfilt' if config.zero_phase else 'causal sosfilt'}); {what}; "
        f"{bridged_fraction:.1%} of the grid bridged over short gaps, {float(np.mean(masked)):.1%} masked"
    )
    return ForceSignal(
        grid=grid,
        values=values,
        raw_n=raw,
        filtered_n=filtered,
        valid=valid,
        config=record,
        description=summary,
        bridged_fraction=bridged_fraction,
        axis=axis,
        convention=decision,
        warnings=warnings,
    )

"""The tangential force: the force along the scan direction [N], from the sensor's force and the probe pose.

The sensor-frame force is rotated into the base frame (the sensor's mounting yaw, then the pose orientation)
and projected on the spine axis; where that is implausible or the pose has no orientation, the sensor axis
that carries the most force in the levels' spatial band is used instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..arrays import FloatArray, Int64Array
from ..errors import ConfigError, SignalError
from ..io.session import PoseTrack, Session, WrenchTrack
from .filters import band_filter
from .grid import SpineAxis, make_grid, position_along_mm, resample
from .rotation import apply_rotations, orientation_known, rotations_at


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
    if orientation_known(pose):
        rotations = rotations_at(pose, t_ns[ok])
        yaw = 0.0 if sensor_yaw_deg is None else float(sensor_yaw_deg)
        base = apply_rotations(rotations, force[ok] @ _rz(yaw).T)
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
        mapped = float(np.mean(apply_rotations(rotations, np.eye(3)[k]) @ axis.direction))
        if abs(mapped) > 0.5:
            sign, sign_from = float(np.sign(mapped)), "from the pose"
    out[ok] = sign * force[ok, k]
    name = "xy"[k]
    desc = (
        f"force along sensor {name} of {frame} (fallback: {reason}); band RMS x {rms[0]:.3g} N, "
        f"y {rms[1]:.3g} N in {band_mm[0]:g}-{band_mm[1]:g} mm; sign {sign_from}"
    )
    return t_ns, out, desc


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

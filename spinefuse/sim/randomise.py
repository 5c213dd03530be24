"""Drawing one session's configuration from a randomisation family.

A session's draw comes from its own seed (`session_rng`: a stream separate from the one the session's physics
uses), and is written into its metadata (`extra.randomisation`, with `extra.family`). A family that draws
nothing (`paper`) leaves the configuration as it is.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from .anatomy import Range, Subject
from .bmode_config import BModeConfig
from .display import DisplayConfig
from .dynamics import ContactModel, ScanProtocol
from .family_ranges import Family
from .session import SimulationConfig

FIXED_SEED_SALT = 12
"""Mixed into a session's seed for its randomisation stream (kept apart from the physics' stream)."""

_REF_MHZ = 7.5  # the default probe's centre frequency, at which BModeConfig's speckle sizes are given


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def _phantom(cfg: BModeConfig) -> BModeConfig:
    """Phantom-like tissue: homogeneous gel (no fat/muscle contrast, no striations), low attenuation, the
    bright line of the block's membrane (the fascia echo), strong plastic-bone echoes, full shadows."""
    return replace(
        cfg,
        skin_db=0.0,
        fat_db=0.0,
        fat_speckle_scale=1.0,
        striation_db=0.0,
        inhomogeneity_db=0.5,
        attenuation_fat_db_cm_mhz=0.5,
        attenuation_muscle_db_cm_mhz=0.5,
        bone_echo_db=34.0,
        shadow_db=20.0,
        ligament_db=0.0,
        flavum_db=8.0,
    )


def _gap_position(rng: np.random.Generator, lo_mm: float, hi_mm: float) -> float:
    """A point in the middle half of the gap [lo, hi] [mm]."""
    return lo_mm + (hi_mm - lo_mm) * float(rng.uniform(0.25, 0.75))


def draw_session_config(
    family: Family,
    subject: Subject,
    base: SimulationConfig,
    rng: np.random.Generator,
    *,
    transverse: bool = True,
) -> SimulationConfig:
    """The configuration of one session of `family`: `base` with every randomised value drawn from `rng`,
    and the drawn values recorded in `randomisation`. `transverse=False` (a lateral sweep) randomises only
    contact and sensing. The family `paper` returns `base` unchanged."""
    if family.draws_nothing:
        return base
    record: dict[str, Any] = {"family": family.name}
    im, ct, sc = family.image, family.contact, family.scan

    # contact and sensing
    sensors = base.sensors
    reports = "on_tissue" if rng.random() < ct.on_tissue_probability else "on_probe"
    yaw = _u(rng, ct.sensor_yaw_deg) * (1.0 if rng.random() < 0.5 else -1.0)
    offset = tuple(float(v) for v in rng.uniform(-ct.force_offset_n, ct.force_offset_n, 3))
    sensors = replace(
        sensors,
        reports=reports,
        force_offset_n=(offset[0], offset[1], offset[2]),
        thermal_drift_n_s=sensors.thermal_drift_n_s
        if ct.thermal_drift_n_s is None
        else _u(rng, ct.thermal_drift_n_s),
        force_noise_n=sensors.force_noise_n if ct.force_noise_n is None else _u(rng, ct.force_noise_n),
    )
    contact: ContactModel = replace(
        base.contact,
        friction=base.contact.friction if ct.friction is None else _u(rng, ct.friction),
        bandwidth_hz=base.contact.bandwidth_hz if ct.bandwidth_hz is None else _u(rng, ct.bandwidth_hz),
        lag_s=_u(rng, ct.lag_s),
    )
    stiffness_scale = _u(rng, ct.stiffness_scale)
    # breathing, probe tilt, stick-slip: drawn only where the family varies them (degenerate ranges draw
    # nothing, so families without them keep their earlier draws)
    breathing = round(_u(rng, ct.breathing_mm), 3)
    if breathing > 0.0:
        contact = replace(contact, breathing_mm=breathing, breathing_hz=round(_u(rng, ct.breathing_hz), 4))
    if ct.tilt_deg[1] > 0.0:
        tilt = _u(rng, ct.tilt_deg) * (1.0 if rng.random() < 0.5 else -1.0)
        contact = replace(contact, tilt_deg=round(tilt, 3))
    stick = round(_u(rng, ct.stick_slip), 4)
    if stick > 0.0:
        k_t = round(_u(rng, ct.skin_shear_stiffness_n_mm), 4)
        contact = replace(contact, stick_slip=stick, skin_shear_stiffness_n_mm=k_t)
    path_k = round(_u(rng, ct.path_stiffness_n_mm), 4)
    if path_k > 0.0:
        contact = replace(contact, path_stiffness_n_mm=path_k)
    record["contact"] = {
        "reports": reports,
        "sensor_yaw_deg": round(base.sensor_yaw_deg + yaw, 3),
        "force_offset_n": [round(v, 4) for v in offset],
        "thermal_drift_n_s": round(sensors.thermal_drift_n_s, 4),
        "force_noise_n": round(sensors.force_noise_n, 4),
        "friction": round(contact.friction, 4),
        "stiffness_scale": round(stiffness_scale, 4),
        "bandwidth_hz": round(contact.bandwidth_hz, 3),
        "lag_s": round(contact.lag_s, 4),
        "breathing_mm": contact.breathing_mm,
        "breathing_hz": contact.breathing_hz,
        "tilt_deg": contact.tilt_deg,
        "stick_slip": contact.stick_slip,
        "skin_shear_stiffness_n_mm": contact.skin_shear_stiffness_n_mm,
        "path_stiffness_n_mm": contact.path_stiffness_n_mm,
    }
    config = replace(
        base,
        sensors=sensors,
        contact=contact,
        sensor_yaw_deg=base.sensor_yaw_deg + yaw,
        stiffness_scale=stiffness_scale,
    )
    if not transverse:
        return replace(config, randomisation=record)

    # the scan
    protocol: ScanProtocol = base.protocol
    if sc.speed_mm_s is not None:
        protocol = replace(protocol, speed_mm_s=round(_u(rng, sc.speed_mm_s), 2))
    start = _u(rng, sc.start_offset_mm)
    partial = []
    vs = subject.vertebrae
    if rng.random() < sc.partial_start_probability:
        k = int(rng.integers(0, 2))  # 0: the gap sacrum–L5, 1: the gap L5–L4
        lo, hi = (subject.sacrum_end_mm, vs[0].start_mm) if k == 0 else (vs[0].end_mm, vs[1].start_mm)
        start = _gap_position(rng, lo, hi)
        partial.append("starts above the sacrum" + (" and L5" if k else ""))
    # the base's own length (a short test scan) is kept, from the drawn start
    end = subject.span_mm if protocol.length_mm is None else start + protocol.length_mm
    if rng.random() < sc.partial_stop_probability:
        k = int(rng.integers(0, 2))  # 0: stop in the gap L2–L1, 1: in the gap L3–L2
        lo, hi = (vs[-2].end_mm, vs[-1].start_mm) if k == 0 else (vs[-3].end_mm, vs[-2].start_mm)
        end = _gap_position(rng, lo, hi)
        partial.append("stops before L1" + (" and L2" if k else ""))
    length = end - start
    pauses = tuple(
        (round(float(p), 2), round(_u(rng, sc.pause_s), 3))
        for p in rng.uniform(0.1 * length, 0.9 * length, int(rng.poisson(sc.pauses_per_scan)))
    )
    reversals = tuple(
        (round(float(p), 2), round(_u(rng, sc.reversal_mm), 3))
        for p in rng.uniform(0.1 * length, 0.9 * length, int(rng.poisson(sc.reversals_per_scan)))
    )
    protocol = replace(
        protocol,
        start_mm=round(start, 3),
        length_mm=round(length, 3),
        pauses=pauses,
        reversals=reversals,
    )
    record["scan"] = {
        "speed_mm_s": protocol.speed_mm_s,
        "start_mm": protocol.start_mm,
        "length_mm": protocol.length_mm,
        "pauses": [list(p) for p in pauses],
        "reversals": [list(r) for r in reversals],
        "partial": partial,
    }

    # image formation
    bmode = base.bmode or BModeConfig()
    phantom = rng.random() < im.phantom_probability
    if phantom:
        bmode = _phantom(bmode)
    changes: dict[str, float] = {}
    probe: dict[str, float] = {}  # recorded, not BModeConfig fields
    for name in ("gain_db", "dynamic_range_db", "tgc_db_cm", "depth_mm", "width_mm"):
        r = getattr(im, name)
        if r is not None:
            changes[name] = round(_u(rng, r), 3)
    if im.frequency_mhz is not None:
        f = round(_u(rng, im.frequency_mhz), 3)
        pulse = 1.0 if im.pulse_length_scale is None else round(_u(rng, im.pulse_length_scale), 3)
        beam = 1.0 if im.beam_width_scale is None else round(_u(rng, im.beam_width_scale), 3)
        changes["frequency_mhz"] = f
        changes["speckle_axial_mm"] = round(bmode.speckle_axial_mm * _REF_MHZ / f * pulse, 4)
        changes["speckle_lateral_mm"] = round(bmode.speckle_lateral_mm * _REF_MHZ / f * beam, 4)
        if im.pulse_length_scale is not None:
            probe["pulse_length_scale"] = pulse
        if im.beam_width_scale is not None:
            probe["beam_width_scale"] = beam
    bmode = replace(bmode, **changes)  # type: ignore[arg-type]
    coupling = round(_u(rng, im.coupling), 3)
    box = (0.0, 0.0, 1.0, 1.0)
    if rng.random() < im.letterbox_probability:
        frac = _u(rng, im.image_box_fraction)
        left = float(rng.uniform(0.0, 1.0 - frac)) if rng.random() < 0.5 else 1.0 - frac  # a side panel
        top, bottom = float(rng.uniform(0.0, 0.08)), 1.0 - float(rng.uniform(0.0, 0.05))
        box = (round(left, 4), round(top, 4), round(left + frac, 4), round(bottom, 4))
    overlay = bool(rng.random() < im.overlay_probability)
    scale = round(_u(rng, im.resolution_scale), 3)
    quality = round(_u(rng, im.jpeg_quality)) if rng.random() < im.jpeg_probability else None
    display = DisplayConfig(image_box=box, resolution_scale=scale, overlay=overlay, jpeg_quality=quality)
    record["image"] = {
        "appearance": "phantom" if phantom else "invivo",
        **changes,
        **probe,
        "coupling": coupling,
        "image_box": list(box),
        "overlay": overlay,
        "resolution_scale": scale,
        "jpeg_quality": quality,
    }
    return replace(
        config,
        protocol=protocol,
        bmode=bmode,
        display=None if display.is_identity else display,
        coupling=coupling,
        randomisation=record,
    )


def session_rng(seed: int) -> np.random.Generator:
    """The randomisation stream of a session with seed `seed` (separate from its physics stream)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), FIXED_SEED_SALT]))

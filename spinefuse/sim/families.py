"""Domain randomisation: named families of simulated sessions, to train on some and test on one held out.

Each family (a `Family`, `sim.family_ranges`) gives the ranges its sessions' image formation, anatomy,
contact and sensing, and scan are drawn from (`sim.randomise.draw_session_config`). Nothing here is tuned to
make any method score well, nor to match the real recordings: `examples/sim_vs_real.py` measures the gaps and
reports them.

The labels stay exact under every draw: they come from the anatomy and the simulated motion (a level is
labelled only when the probe passed over all of it), never from the images or the force. The family `paper`
draws nothing: its sessions are byte-identical to the unrandomised simulator's.
"""

from __future__ import annotations

from dataclasses import replace

from ..checks import unknown_message
from ..errors import InputError
from .anatomy import AnatomyRanges
from .family_ranges import ContactRanges, Family, ImageRanges, ScanRanges

_ADULT = AnatomyRanges(
    spacing_mm=(30.0, 40.0),
    spacing_limits_mm=(28.0, 42.0),
    extent_mm=(14.0, 24.0),
    process_height_mm=(12.0, 22.0),
    lordosis_mm=(0.0, 15.0),
    tip_rounding_mm=(1.5, 5.0),
    sacrum_tilt=(0.0, 0.3),
)
_INVIVO_IMAGE = ImageRanges(
    gain_db=(-10.0, 10.0),
    dynamic_range_db=(30.0, 80.0),
    tgc_db_cm=(6.0, 16.0),
    frequency_mhz=(5.0, 12.0),
    pulse_length_scale=(0.7, 1.75),
    beam_width_scale=(0.7, 1.5),
    depth_mm=(40.0, 60.0),
    width_mm=(38.0, 50.0),
    coupling=(0.75, 1.0),
)
_NATIVE_SENSOR = ContactRanges(
    sensor_yaw_deg=(0.0, 3.0),
    force_offset_n=0.3,
    thermal_drift_n_s=(0.0, 0.05),
    force_noise_n=(0.02, 0.15),
    friction=(0.05, 0.4),
    stiffness_scale=(0.5, 2.5),
    bandwidth_hz=(0.5, 4.0),
    lag_s=(0.0, 0.02),
    breathing_mm=(0.0, 3.0),
    tilt_deg=(0.0, 8.0),
    stick_slip=(0.0, 0.4),
    skin_shear_stiffness_n_mm=(0.1, 1.2),
    path_stiffness_n_mm=(0.0, 0.5),
)
_OPERATOR = ScanRanges(start_offset_mm=(-3.0, 8.0), pauses_per_scan=0.3, reversals_per_scan=0.3)

FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family("paper", "the unrandomised simulator (the paper's probe, sensor and protocol)"),
        Family(
            "invivo",
            "in-vivo-like adults: scanner settings, probe, anatomy, contact and operator all varied",
            anatomy=_ADULT,
            image=_INVIVO_IMAGE,
            contact=_NATIVE_SENSOR,
            scan=_OPERATOR,
        ),
        Family(
            "phantom",
            "spine phantoms: homogeneous gel, plastic bone, 25–45 mm spacing, a letterboxed grabber capture",
            anatomy=replace(
                _ADULT,
                bmi=(19.0, 26.0),
                spacing_mm=(25.0, 45.0),
                spacing_limits_mm=(25.0, 45.0),
                spacing_jitter_mm=0.5,
                lordosis_mm=(0.0, 6.0),
            ),
            image=replace(
                _INVIVO_IMAGE,
                phantom_probability=1.0,
                coupling=(0.9, 1.0),
                letterbox_probability=0.7,
                image_box_fraction=(0.7, 0.95),
                overlay_probability=0.7,
            ),
            # a phantom on the table does not breathe
            contact=replace(
                _NATIVE_SENSOR, friction=(0.03, 0.15), stiffness_scale=(0.8, 2.5), breathing_mm=(0.0, 0.0)
            ),
            scan=_OPERATOR,
        ),
        Family(
            "lowcontrast",
            "hard in-vivo images: heavy or muscular subjects, low dynamic range and gain, poor coupling",
            anatomy=replace(_ADULT, bmi=(26.0, 35.0)),
            image=replace(
                _INVIVO_IMAGE,
                gain_db=(-10.0, 0.0),
                dynamic_range_db=(40.0, 55.0),
                frequency_mhz=(5.0, 8.0),
                coupling=(0.5, 0.85),
            ),
            contact=_NATIVE_SENSOR,
            scan=_OPERATOR,
        ),
        Family(
            "foreign-sensor",
            "another group's F/T sensor: reports the probe's force on the tissue, yawed 10–60°, noisier",
            anatomy=_ADULT,
            image=_INVIVO_IMAGE,
            contact=replace(
                _NATIVE_SENSOR,
                on_tissue_probability=1.0,
                sensor_yaw_deg=(10.0, 60.0),
                force_offset_n=1.0,
                force_noise_n=(0.05, 1.0),
            ),
            scan=_OPERATOR,
        ),
        Family(
            "fast-scan",
            "fast scans (25–40 mm/s) with a slower, lagging controller",
            anatomy=_ADULT,
            image=_INVIVO_IMAGE,
            contact=replace(_NATIVE_SENSOR, bandwidth_hz=(0.5, 2.5), lag_s=(0.01, 0.04)),
            scan=replace(_OPERATOR, speed_mm_s=(25.0, 40.0)),
        ),
        Family(
            "grabber",
            "frame-grabber artefacts: letterbox, overlays, lower resolution, JPEG (quality 20–80)",
            anatomy=_ADULT,
            image=replace(
                _INVIVO_IMAGE,
                letterbox_probability=0.8,
                image_box_fraction=(0.6, 0.95),
                overlay_probability=0.9,
                resolution_scale=(0.4, 0.9),
                jpeg_probability=1.0,
                jpeg_quality=(20.0, 80.0),
            ),
            contact=_NATIVE_SENSOR,
            scan=_OPERATOR,
        ),
        Family(
            "partial-scan",
            "scans that start above the sacrum or stop before L1, with pauses and small reversals",
            anatomy=_ADULT,
            image=_INVIVO_IMAGE,
            contact=_NATIVE_SENSOR,
            scan=replace(
                _OPERATOR,
                pauses_per_scan=1.0,
                reversals_per_scan=1.0,
                partial_start_probability=0.5,
                partial_stop_probability=0.5,
            ),
        ),
    )
}
"""The named families (`list_families()` gives their names)."""


def list_families() -> tuple[str, ...]:
    """Names of the randomisation families, in a fixed order."""
    return tuple(FAMILIES)


def get_family(name: str | Family) -> Family:
    """The family called `name` (a `Family` passes through); `InputError` (a `ValueError`) naming the known
    ones otherwise."""
    if isinstance(name, Family):
        return name
    if name not in FAMILIES:
        raise InputError(unknown_message("randomisation family", name, FAMILIES))
    return FAMILIES[name]

"""Domain randomisation: named families of simulated sessions, to train on some and test on one held out.

A `Family` is a set of ranges (frozen dataclasses, uniform draws unless stated) over four groups:

* `ImageRanges` — image formation: gain, dynamic range, TGC, probe frequency (which sets the speckle size),
  imaging depth and probe width (which with the frame size set resolution and pixel aspect), reverberation,
  in-vivo-like or phantom-like tissue, and the frame grabber (letterbox, overlays, resolution, JPEG);
* `anatomy.AnatomyRanges` — process spacing, height and shape, sacrum shape, curvature;
* `ContactRanges` — contact and sensing: the sensor's sign convention and mounting yaw, offset, drift and
  noise, friction, tissue stiffness, the controller's bandwidth and lag;
* `ScanRanges` — start offset, speed, pauses, small reversals, partial scans (starting above the sacrum or
  stopping before L1).

Each range's source is given beside it. Nothing here is tuned to make any method score well, nor to match
the real recordings: `examples/sim_vs_real.py` measures the gaps and reports them.

The labels stay exact under every draw: they come from the anatomy and the simulated motion (a level is
labelled only when the probe passed over all of it), never from the images or the force.

Cohorts of different families drawn with the same seed have different subjects (`Family.seed_salt`), so a
leave-one-family-out study never meets a training subject again in its test family.

A session's draw comes from its own seed (a stream separate from the one the session's physics uses), and is
written into its metadata (`extra.randomisation`, with `extra.family`). The family `paper` draws nothing: its
sessions are byte-identical to the unrandomised simulator's.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..checks import unknown_message
from ..config import Config
from ..errors import InputError
from .anatomy import AnatomyRanges, Range, Subject
from .bmode import BModeConfig
from .display import DisplayConfig
from .dynamics import ContactModel, ScanProtocol
from .session import SimulationConfig

FIXED_SEED_SALT = 12
"""Mixed into a session's seed for its randomisation stream (kept apart from the physics' stream)."""

_REF_MHZ = 7.5  # the default probe's centre frequency, at which BModeConfig's speckle sizes are given


@dataclass(frozen=True)
class ImageRanges(Config):
    """Image formation. Degenerate ranges (low = high) fix a value; `None` keeps the renderer's default.

    Sources: display dynamic range 30–80 dB and gain ±10 dB are the controls of clinical scanners'
    musculoskeletal presets (Szabo, "Diagnostic Ultrasound Imaging: Inside Out", 2004, ch. 10, display and
    log compression; the low end, 30–40 dB, is the high-contrast setting operators pick to make bone and
    needle echoes stand out, which also widens the speckle's gray-level spread by 255 / DR per dB);
    soft-tissue attenuation 0.5–1 dB/cm/MHz one way (Szabo 2004, table 4.x; Goss et al. 1978) is 7.5–15
    dB/cm round trip at 7.5 MHz, which operators roughly undo with TGC slopes of ~6–16 dB/cm;
    linear arrays for the lumbar spine run at 5–12 MHz; speckle cell size scales with the wavelength: axial
    with the pulse length (∝ 1/f), lateral with λ·F-number (∝ 1/f) (Wagner et al. 1983, "Statistics of
    speckle in ultrasound B-scans", IEEE Trans. Sonics Ultrason. 30:156–163); lumbar presets image 4–7 cm
    deep (the paper: 4 cm) with 38–50 mm linear footprints; reverberation between the probe face and skin
    appears when coupling is imperfect.
    """

    gain_db: Range | None = None
    dynamic_range_db: Range | None = None
    tgc_db_cm: Range | None = None
    frequency_mhz: Range | None = None
    """Centre frequency [MHz]; the speckle sizes scale with 7.5 MHz / f from the renderer's defaults."""
    pulse_length_scale: Range | None = None
    """Axial speckle size at a given centre frequency, relative to the renderer's probe [factor]: the pulse
    length goes as 1 / (fractional bandwidth · f), and linear arrays' −6 dB fractional bandwidths run from
    ~40 % (older or narrow-band probes) to ~100 % (broadband composite arrays) (Szabo 2004, ch. 5 and 7),
    i.e. about a ~70 % probe: 0.7–1.75."""
    beam_width_scale: Range | None = None
    """Lateral speckle size at a given centre frequency, relative to the renderer's probe [factor]: the
    beam width goes as λ · F-number, and a linear array's F-number (focal depth over active aperture) runs
    from ~1–2 near its focus to 3–4 away from it or with a narrow aperture (Szabo 2004, ch. 7; Wagner et al.
    1983), so the same probe's speckle is 0.7–1.5× as wide as the renderer's."""
    depth_mm: Range | None = None
    width_mm: Range | None = None
    coupling: Range = (1.0, 1.0)
    """Baseline gel coupling [0, 1]: below ~0.9 reverberation bands appear under the skin."""
    phantom_probability: float = 0.0
    """Probability that the session images a phantom (homogeneous gel, no fat or muscle texture, strong
    plastic-bone echoes with complete shadows; gelatine/agar attenuate ~0.5 dB/cm/MHz)."""
    letterbox_probability: float = 0.0
    image_box_fraction: Range = (1.0, 1.0)
    """Width of the scanner image in the frame when letterboxed [fraction]; the real capture in
    shared/external/spine-us shows ~0.81 (520 of 640 px)."""
    overlay_probability: float = 0.0
    resolution_scale: Range = (1.0, 1.0)
    jpeg_probability: float = 0.0
    jpeg_quality: Range = (30.0, 95.0)


@dataclass(frozen=True)
class ContactRanges(Config):
    """Contact and sensing.

    Sources: ATI/Schunk Gamma F/T sensors (SI-65-5) resolve 1/80 N (Fx, Fy) and 1/40 N (Fz) (ATI F/T
    catalogue); their noise in practice is a few counts, ~0.02–0.15 N, and a tared reading keeps a bias of a
    few tenths of a newton and drifts by ~0.01–0.05 N/s while warming up. Robots' built-in wrench estimates
    (e.g. Universal Robots e-Series, which recorded the real CSV in shared/external) are far noisier (~1 N
    precision, datasheet). A sensor mounted by another group may be yawed about the probe axis by any angle
    and report the force of the probe on the tissue instead of the tissue on the probe. Friction of a probe on
    gel-lubricated skin: μ ~0.05–0.3 (lubricated skin 0.05–0.2, drying gel towards dry-skin values ~0.3–0.5;
    Derler & Gerhardt 2012, "Tribology of skin", Tribol. Lett. 45:1–27). Indentation stiffness of back soft
    tissue varies ~2–3× across subjects (Zheng & Mak 1996, IEEE Trans. Biomed. Eng. 43:912–918), and the same
    subject's paraspinal muscles stiffen further when they brace against the probe, hence a range of
    0.5–2.5× about the subject's own stiffness. Robot force control for ultrasound runs at a closed-loop
    bandwidth from well below to well above 1 Hz: a compliance force controller on a UR5 reached ~17 Hz
    (Mathiassen et al. 2016, "An ultrasound robotic system using the commercial robot UR5", Front. Robot. AI
    3:1), while admittance controllers of robotic ultrasound lag by more than 90° already at respiratory
    rates (~0.3 Hz; the admittance baseline benchmarked in Int. J. Robot. Res., 2026,
    doi:10.1177/02783649261441635), and force loops around soft tissue are tuned conservatively for the
    patient's safety: 0.5–4 Hz here. The loop's tracking error follows from its bandwidth: the
    surface's relief, the lordosis ramp and breathing all show in the force by the part the loop cannot
    follow, times the tissue stiffness. Feedback lags 1–5 ms (FRI cycle) to tens of ms (sensor low-pass
    filters, ROS transport).
    """

    on_tissue_probability: float = 0.0
    """Probability that the sensor reports the probe's force on the tissue (all signs flipped)."""
    sensor_yaw_deg: Range = (0.0, 0.0)
    """Magnitude of the mounting yaw about the probe axis [deg]; its sign is drawn."""
    force_offset_n: float = 0.0
    """Residual bias per axis drawn in ±this [N]."""
    thermal_drift_n_s: Range | None = None
    force_noise_n: Range | None = None
    friction: Range | None = None
    stiffness_scale: Range = (1.0, 1.0)
    bandwidth_hz: Range | None = None
    lag_s: Range = (0.0, 0.0)
    breathing_mm: Range = (0.0, 0.0)
    """Peak-to-peak respiratory displacement of the back surface along the probe axis [mm]. Prone subjects
    breathe with their abdomen against the table, which moves the lower back: pelvic targets tracked in
    prone patients oscillate with respiration by ~1–3 mm, more than supine (Butler et al. 2013,
    "Intrafraction displacement of prone versus supine prostate positioning monitored by real-time
    electromagnetic tracking", J. Appl. Clin. Med. Phys. 14:198–208); 0 is a held breath (the paper's
    protocol), up to 3 mm free quiet breathing over a long scan."""
    breathing_hz: Range = (0.2, 0.33)
    """Respiratory rate [Hz]: adults at rest breathe 12–20 times a minute (standard clinical vital-sign
    range); drawn only where `breathing_mm` is not zero."""
    tilt_deg: Range = (0.0, 0.0)
    """Magnitude of the probe's pitch from the surface normal in the scan plane [deg]; its sign is drawn.
    A robot that holds the orientation it was placed with meets the back at the placement error plus the
    change of the surface slope under it; systems that servo the probe to the normal still leave errors of
    a few degrees (Jiang et al. 2020, "Automatic normal positioning of robotic ultrasound probe based only on
    confidence map optimization and force measurement", IEEE Robot. Autom. Lett. 5:1342–1349)."""
    stick_slip: Range = (0.0, 0.0)
    """Static friction of the skin in excess of the kinetic one, as a fraction of it. Skin's static friction
    exceeds its kinetic friction and shows stick-slip, more so as the gel dries or is absorbed (Derler &
    Gerhardt 2012, above; Adams et al. 2007, "Friction and lubrication of human skin", Tribol. Lett.
    26:239–253); 0 is a well-lubricated contact that slides smoothly."""
    skin_shear_stiffness_n_mm: Range = (0.5, 0.5)
    """Tangential stiffness of the stuck tissue under the probe [N/mm], G·A/h: a shear modulus G of soft
    tissue of 5–30 kPa (a third of the Young's moduli measured by indentation, Zheng & Mak 1996) over a
    footprint A ≈ 4 cm² and a compliant layer h of 10–20 mm gives ~0.1–1.2 N/mm."""
    path_stiffness_n_mm: Range = (0.0, 0.0)
    """Stiffness of an impedance controller's spring to its planned straight path [N/mm] (0: pure force
    control). The paper's robot (KUKA LBR iiwa) offers Cartesian impedance control with translational
    stiffness 0–5000 N/m (KUKA Sunrise.OS manual, CartesianImpedanceControlMode); robotic ultrasound uses
    the compliant end, a few hundred N/m with the contact force fed forward, so that a back bulging from the
    path by millimetres moves the force by newtons: 0–0.5 N/mm."""


@dataclass(frozen=True)
class ScanRanges(Config):
    """The scan. Sources: speeds 5–40 mm/s are the paper's (Table I: 5 mm/s sweeps, 12/20/40 mm/s scans);
    the operator places the probe anywhere over the caudal sacrum (a few mm either way); pauses and small
    reversals are the hesitations of a teleoperated or safety-limited robot (a stop when a force limit trips,
    a correction back by a few mm)."""

    speed_mm_s: Range | None = None
    """Overrides the protocol's speed for transverse scans (None: keep Table I's)."""
    start_offset_mm: Range = (0.0, 0.0)
    pauses_per_scan: float = 0.0
    """Mean number of pauses (Poisson)."""
    pause_s: Range = (0.3, 1.5)
    reversals_per_scan: float = 0.0
    reversal_mm: Range = (1.0, 4.0)
    partial_start_probability: float = 0.0
    """Probability that the scan starts in an interspinous gap above the sacrum (it misses the sacrum, and
    L5 too when it starts above L5)."""
    partial_stop_probability: float = 0.0
    """Probability that the scan stops in an interspinous gap below L1 (it misses L1, and L2 too)."""


@dataclass(frozen=True)
class Family:
    """A named randomisation family."""

    name: str
    description: str
    anatomy: AnatomyRanges = field(default_factory=AnatomyRanges)
    image: ImageRanges = field(default_factory=ImageRanges)
    contact: ContactRanges = field(default_factory=ContactRanges)
    scan: ScanRanges = field(default_factory=ScanRanges)

    @property
    def draws_nothing(self) -> bool:
        """True for a family that leaves every session as the unrandomised simulator makes it."""
        return (
            self.anatomy == AnatomyRanges()
            and self.image == ImageRanges()
            and self.contact == ContactRanges()
            and self.scan == ScanRanges()
        )

    @property
    def seed_salt(self) -> int | None:
        """Mixed into a cohort's seed so that families never share subjects (None for a family that draws
        nothing: its cohort is the unrandomised one)."""
        return None if self.draws_nothing else zlib.crc32(self.name.encode())

    def describe(self) -> dict[str, Any]:
        """The family's ranges, JSON-ready (for manifests and reports)."""
        return {
            "name": self.name,
            "description": self.description,
            "anatomy": self.anatomy.to_dict(),
            "image": self.image.to_dict(),
            "contact": self.contact.to_dict(),
            "scan": self.scan.to_dict(),
        }


# ---------------------------------------------------------------------------------------------- families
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


# ---------------------------------------------------------------------------------------------- drawing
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

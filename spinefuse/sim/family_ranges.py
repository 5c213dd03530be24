"""What a randomisation family is: the ranges its sessions are drawn from, in four groups.

A `Family` is a set of ranges (frozen dataclasses, uniform draws unless stated) over four groups:

* `ImageRanges` — image formation: gain, dynamic range, TGC, probe frequency (which sets the speckle size),
  imaging depth and probe width (which with the frame size set resolution and pixel aspect), reverberation,
  in-vivo-like or phantom-like tissue, and the frame grabber (letterbox, overlays, resolution, JPEG);
* `anatomy.AnatomyRanges` — process spacing, height and shape, sacrum shape, curvature;
* `ContactRanges` — contact and sensing: the sensor's sign convention and mounting yaw, offset, drift and
  noise, friction, tissue stiffness, the controller's bandwidth and lag;
* `ScanRanges` — start offset, speed, pauses, small reversals, partial scans (starting above the sacrum or
  stopping before L1).

Each range's source is given beside it. Cohorts of different families drawn with the same seed have
different subjects (`Family.seed_salt`), so a leave-one-family-out study never meets a training subject again
in its test family. The named families are in `sim.families`; `sim.randomise` draws a session from one.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any

from ..config import Config
from .anatomy import AnatomyRanges, Range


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

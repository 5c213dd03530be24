"""Simulated subjects: sacrum and lumbar spinous processes, soft tissue from BMI, the back surface.

Coordinates: `s` [mm] runs along the spine from the start of the scan (over the sacrum) cranially; depth
`d` [mm] runs from the skin into the body. Values and their sources (approximate population ranges):

* Level spacing (centre to centre of neighbouring lumbar spinous processes) 30–45 mm, with small
  level-to-level variation — lumbar vertebral body height ~25–30 mm plus disc ~10 mm (the paper and
  standard anatomy texts).
* Spinous-process extent along the spine (its cranio-caudal height at the tip) 15–22 mm; the rest of each
  spacing is the interspinous gap.
* Skin-to-spinous-process depth grows with BMI: about 10–15 mm at BMI 20 and 25–35 mm at BMI 30 (reported
  in ultrasound studies of lumbar soft-tissue thickness); skin itself ~2 mm.
* Lumbar lordosis: the back surface is concave by a few millimetres to ~15 mm over the lumbar span.
* Bony relief reaches the skin attenuated and widened by the soft tissue between them; muscular subjects
  have stiffer paraspinal tissue that attenuates it further.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spinefuse.checks import check_range
from spinefuse.config import Config

from ..arrays import FloatArray

LEVELS: tuple[str, ...] = ("L5", "L4", "L3", "L2", "L1")


@dataclass(frozen=True)
class Vertebra:
    """One lumbar spinous process: its centre and extent along the spine [mm], tip depth below skin [mm]."""

    level: str
    centre_mm: float
    extent_mm: float
    tip_depth_mm: float
    tip_width_mm: float
    lamina_depth_mm: float
    facet_offset_mm: float

    @property
    def start_mm(self) -> float:
        return self.centre_mm - self.extent_mm / 2

    @property
    def end_mm(self) -> float:
        return self.centre_mm + self.extent_mm / 2


@dataclass(frozen=True)
class Subject:
    """A simulated subject. `muscularity` in [0, 1]: 0 slight, 1 very muscular paraspinals."""

    subject_id: str
    bmi: float
    sex: str
    muscularity: float
    skin_mm: float
    fat_mm: float
    muscle_mm: float
    sacrum_end_mm: float
    sacrum_depth_mm: float
    lordosis_mm: float
    vertebrae: tuple[Vertebra, ...]
    tissue_stiffness_n_mm: float
    seed: int = 0
    extra: dict[str, float] = field(default_factory=dict)
    tip_rounding_mm: float = 3.0
    """How much deeper a spinous process's tip lies at the ends of its extent than in its middle [mm]."""
    sacrum_tilt: float = 0.0
    """Slope of the sacral plate [mm depth per mm]: it lies deeper towards the caudal end (0: flat)."""

    @property
    def span_mm(self) -> float:
        """From the scan start to just past the last level's spinous process [mm]."""
        return self.vertebrae[-1].end_mm + 25.0

    def level_at(self, s_mm: float) -> str | None:
        """The level whose spinous process lies under `s_mm`, 'S' over the sacrum, None over a gap."""
        if s_mm <= self.sacrum_end_mm:
            return "S"
        for v in self.vertebrae:
            if v.start_mm <= s_mm <= v.end_mm:
                return v.level
        return None

    def bone_profile(self, s_mm: FloatArray) -> FloatArray:
        """Depth [mm] below the (uncompressed, flat) skin of the most superficial midline bone at each `s`;
        +inf where only soft tissue lies within reach (interspinous gaps reach down to the laminae)."""
        depth = np.full(s_mm.shape, np.inf)
        sac = s_mm <= self.sacrum_end_mm
        depth[sac] = self.sacrum_depth_mm + self.sacrum_tilt * (self.sacrum_end_mm - s_mm[sac])
        for v in self.vertebrae:
            u = (s_mm - v.centre_mm) / (v.extent_mm / 2)
            inside = np.abs(u) <= 1.0
            # a rounded tip: deepest at the edges of its extent, shallowest in the middle
            depth[inside] = np.minimum(depth[inside], v.tip_depth_mm + self.tip_rounding_mm * u[inside] ** 2)
        return depth

    def surface_relief_mm(self, s_mm: FloatArray, compression_mm: float = 0.0) -> FloatArray:
        """Height of the skin above a smooth back [mm] caused by the bones beneath.

        Bony relief (tip height over the neighbouring gap) is carried to the skin attenuated by the tissue
        above it, exp(-t/λ), and widened by a Gaussian of width ~0.3 t + 2 mm. Bulky paraspinal muscles
        on both sides carry the (40 mm wide) transverse probe over the midline, scaling the relief by
        1 − 0.7 × muscularity. `compression_mm` is how far the probe has pressed the tissue in: compressed
        tissue is thinner, so relief grows with contact force.
        """
        ds = float(np.median(np.diff(s_mm))) if len(s_mm) > 1 else 1.0
        bone = self.bone_profile(s_mm)
        reach = self.vertebrae[0].lamina_depth_mm
        height = np.clip(reach - np.minimum(bone, reach), 0.0, None)
        thickness = max(2.0, self.skin_mm + self.fat_mm - compression_mm)
        attenuation = np.exp(-thickness / 18.0)
        bridging = 1.0 - 0.7 * self.muscularity  # bulky paraspinals carry the probe over the midline
        sigma_mm = 0.3 * thickness + 2.0
        kernel_s = np.arange(-4 * sigma_mm, 4 * sigma_mm + ds, ds)
        kernel = np.exp(-0.5 * (kernel_s / sigma_mm) ** 2)
        kernel /= kernel.sum()
        smooth = np.convolve(np.pad(height, len(kernel), mode="edge"), kernel, mode="same")[
            len(kernel) : -len(kernel)
        ]
        return np.asarray(0.15 * attenuation * bridging * smooth)

    def lordosis_height_mm(self, s_mm: FloatArray) -> FloatArray:
        """Height of the back surface along the scan due to lordosis [mm] (0 at both ends, concave)."""
        span = self.span_mm
        x = np.clip(s_mm / span, 0.0, 1.0)
        return np.asarray(-4.0 * self.lordosis_mm * x * (1.0 - x))


Range = tuple[float, float]
"""A closed interval (low, high) a value is drawn from uniformly."""


@dataclass(frozen=True)
class AnatomyRanges(Config):
    """Ranges the anatomy of a simulated subject is drawn from (uniform unless stated); the defaults are the
    simulator's original adult population, so `sample_subject` without ranges is unchanged.

    Sources of the numbers (approximate population values, rounded):

    * Level spacing (centre to centre of neighbouring lumbar spinous processes): lumbar vertebral body height
      ~26–29 mm plus intervertebral disc ~9–12 mm gives ~35–40 mm in adults (Zhou et al. 2000, "Geometrical
      dimensions of the lumbar vertebrae – analysis of data from digitised CT images", Eur Spine J 9:242–248;
      Panjabi et al. 1992, "Human lumbar vertebrae: quantitative three-dimensional anatomy", Spine
      17:299–306); smaller adults and degenerated (narrowed) discs bring it to ~30 mm. Spine phantoms are
      often scaled or simplified: 25–45 mm covers both.
    * Spinous-process height along the spine at its tip ~15–22 mm (Panjabi et al. 1992 give ~ 15–20 mm for
      the lumbar spinous-process height); `extent_mm`.
    * Tip-to-lamina depth (how far the spinous process stands proud of the laminae) ~14–20 mm (same source:
      spinous-process length ~ 30 mm of which the superficial part is imaged); `process_height_mm`.
    * Lumbar lordosis: the back surface is concave by a few mm to ~15 mm over the lumbar span.
    * Sacrum: the plate is flat in the transverse plane and tilts deeper caudally (sacral slope ~ 30–50° of
      the S1 endplate, of which the dorsal surface under the probe shows a few tenths of a mm per mm).
    """

    bmi: Range = (20.0, 30.0)
    spacing_mm: Range = (32.0, 40.0)
    spacing_jitter_mm: float = 1.5
    """Level-to-level variation of the spacing (std) [mm]."""
    spacing_limits_mm: Range | None = None
    """If set, every individual spacing is clipped into this range [mm] (a family's stated range)."""
    male_scale: float = 1.05
    """Male vertebrae are a few per cent larger (spacing, extent, facet offset) [factor]."""
    extent_mm: Range = (15.0, 22.0)
    tip_depth_extra_mm: Range = (1.0, 4.0)
    """Tip depth below the fat layer, before 0.3 × muscle is added [mm]."""
    tip_width_mm: Range = (6.0, 10.0)
    process_height_mm: Range = (14.0, 20.0)
    """Depth of the laminae below the tip [mm]."""
    facet_offset_mm: Range = (14.0, 20.0)
    sacrum_end_mm: Range = (22.0, 32.0)
    sacrum_extra_depth_mm: Range = (4.0, 8.0)
    """Depth of the sacral plate below the muscle layer [mm]."""
    lordosis_mm: Range = (2.0, 8.0)
    tip_rounding_mm: Range | None = None
    """Rounding of the tip along the spine [mm] (None: the fixed 3 mm of the original model, not drawn)."""
    sacrum_tilt: Range | None = None
    """Caudal tilt of the sacral plate [mm/mm] (None: flat, not drawn)."""
    fat_per_bmi_mm: float = 1.5
    """Subcutaneous fat per BMI unit above 18 [mm] (ultrasound soft-tissue thickness studies)."""


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1]))


BMI_RANGE_KG_M2: tuple[float, float] = (15.0, 45.0)
"""BMIs [kg/m²] a subject can be asked for (`sample_subject(bmi=...)` through the commands)."""


def check_bmi(bmi: float, what: str = "BMI") -> float:
    """`bmi` [kg/m²] when it lies in `BMI_RANGE_KG_M2`; else `ConfigError`
    "WHAT 80 is outside the simulator's range 15-45 kg/m²"."""
    low, high = BMI_RANGE_KG_M2
    return check_range(what, bmi, low, high, unit="kg/m²", range_name="the simulator's range")


def sample_subject(
    rng: np.random.Generator,
    subject_id: str,
    *,
    bmi: float | None = None,
    sex: str | None = None,
    muscularity: float | None = None,
    ranges: AnatomyRanges | None = None,
) -> Subject:
    """Draw a subject with anatomically plausible, randomly varied geometry (see the module docstring and
    `AnatomyRanges`; without `ranges`, the original adult population)."""
    r = ranges or AnatomyRanges()
    bmi = _u(rng, r.bmi) if bmi is None else float(bmi)
    sex = str(rng.choice(["female", "male"])) if sex is None else sex
    muscularity = float(rng.beta(2.0, 4.0)) if muscularity is None else float(muscularity)
    scale = r.male_scale if sex == "male" else 1.0
    spacing = _u(rng, r.spacing_mm) * scale
    skin = _u(rng, (1.5, 2.5))
    fat = float(np.clip(r.fat_per_bmi_mm * (bmi - 18.0) + rng.normal(0.0, 2.0), 2.0, None)) * (
        1.15 if sex == "female" else 1.0
    )
    muscle = float(rng.uniform(3.0, 6.0) + 4.0 * muscularity)
    sacrum_end = _u(rng, r.sacrum_end_mm)
    sacrum_depth = skin + fat + muscle + _u(rng, r.sacrum_extra_depth_mm)
    vertebrae = []
    centre = sacrum_end + spacing * float(rng.uniform(0.55, 0.7))
    for level in LEVELS:
        extent = _u(rng, r.extent_mm) * scale
        tip = skin + fat + _u(rng, r.tip_depth_extra_mm) + 0.3 * muscle
        vertebrae.append(
            Vertebra(
                level=level,
                centre_mm=round(centre, 3),
                extent_mm=round(extent, 3),
                tip_depth_mm=round(tip, 3),
                tip_width_mm=round(_u(rng, r.tip_width_mm), 3),
                lamina_depth_mm=round(tip + _u(rng, r.process_height_mm), 3),
                facet_offset_mm=round(_u(rng, r.facet_offset_mm) * scale, 3),
            )
        )
        step = spacing + float(rng.normal(0.0, r.spacing_jitter_mm))
        if r.spacing_limits_mm is not None:
            step = float(np.clip(step, *r.spacing_limits_mm))
        centre += step
    stiffness = float(
        np.clip(2.2 - 0.05 * (bmi - 20.0) + 1.2 * muscularity + rng.normal(0.0, 0.15), 0.8, None)
    )
    lordosis = _u(rng, r.lordosis_mm)
    rounding = 3.0 if r.tip_rounding_mm is None else _u(rng, r.tip_rounding_mm)
    tilt = 0.0 if r.sacrum_tilt is None else _u(rng, r.sacrum_tilt)
    return Subject(
        subject_id=subject_id,
        bmi=round(bmi, 2),
        sex=sex,
        muscularity=round(muscularity, 3),
        skin_mm=round(skin, 3),
        fat_mm=round(fat, 3),
        muscle_mm=round(muscle, 3),
        sacrum_end_mm=round(sacrum_end, 3),
        sacrum_depth_mm=round(sacrum_depth, 3),
        lordosis_mm=round(lordosis, 3),
        vertebrae=tuple(vertebrae),
        tissue_stiffness_n_mm=round(stiffness, 3),
        tip_rounding_mm=round(rounding, 3),
        sacrum_tilt=round(tilt, 4),
    )


@dataclass(frozen=True)
class CrossSection:
    """What a transverse probe at `s_mm` images, as plain geometry for the B-mode renderer.

    Depths are below the skin surface under the probe [mm], lateral positions from the midline [mm].
    `kind` is 'sacrum', 'vertebra' or 'gap'; `tip_presence` in [0, 1] says how much of a spinous process
    lies in the beam (it ramps up and down over the first and last millimetres of its extent).
    """

    s_mm: float
    kind: str
    skin_mm: float
    fat_mm: float
    muscle_mm: float
    tip_depth_mm: float
    tip_width_mm: float
    tip_presence: float
    lamina_depth_mm: float
    lamina_offset_mm: float
    sacrum_depth_mm: float
    level: str | None


def cross_section(subject: Subject, s_mm: float, compression_mm: float = 0.0) -> CrossSection:
    """The transverse section under the probe at `s_mm`, with soft tissue compressed by `compression_mm`
    (fat takes the compression first, muscle keeps at least half its thickness)."""
    fat = max(1.0, subject.fat_mm - compression_mm)
    left = max(0.0, compression_mm - (subject.fat_mm - fat))
    muscle = max(0.5 * subject.muscle_mm, subject.muscle_mm - left)
    squeeze = (subject.skin_mm + subject.fat_mm + subject.muscle_mm) - (subject.skin_mm + fat + muscle)
    nearest = min(subject.vertebrae, key=lambda v: abs(v.centre_mm - s_mm))
    level = subject.level_at(s_mm)
    ramp_mm = 3.0
    presence = 0.0
    tip_depth = nearest.tip_depth_mm
    if level not in (None, "S"):
        edge = min(s_mm - nearest.start_mm, nearest.end_mm - s_mm)
        presence = float(np.clip(edge / ramp_mm, 0.0, 1.0))
        tip_depth = float(subject.bone_profile(np.array([s_mm]))[0])  # the rounded tip: deeper at its ends
    kind = "sacrum" if level == "S" else ("vertebra" if level else "gap")
    return CrossSection(
        s_mm=float(s_mm),
        kind=kind,
        skin_mm=subject.skin_mm,
        fat_mm=fat,
        muscle_mm=muscle,
        tip_depth_mm=max(subject.skin_mm + 1.0, tip_depth - squeeze),
        tip_width_mm=nearest.tip_width_mm,
        tip_presence=presence,
        lamina_depth_mm=max(subject.skin_mm + 2.0, nearest.lamina_depth_mm - squeeze),
        lamina_offset_mm=nearest.facet_offset_mm,
        sacrum_depth_mm=max(
            subject.skin_mm + 1.0,
            subject.sacrum_depth_mm + subject.sacrum_tilt * max(0.0, subject.sacrum_end_mm - s_mm) - squeeze,
        ),
        level=level if level not in (None, "S") else None,
    )

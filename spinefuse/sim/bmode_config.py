"""The parameters of the B-mode renderers: probe, scanner, tissue, bone and degradations (`BModeConfig`)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

from spinefuse.checks import check_option
from spinefuse.config import Config


@dataclass(frozen=True)
class BModeConfig(Config):
    """Probe, scanner and tissue parameters of the transverse B-mode renderer (the paper's probe by default).

    Levels in dB are relative to paraspinal muscle just under the skin at 0 dB gain, which the display maps
    to `tissue_gray` (the gray level of the speckle median); `dynamic_range_db` spans 0–255.
    """

    PRESETS: ClassVar[tuple[str, ...]] = ("paper", "fast")

    width_px: int = 800  # frame width [px] (paper's frame grabber: 800×600)
    height_px: int = 600  # frame height [px]
    depth_mm: float = 40.0  # imaging depth [mm]
    width_mm: float = 38.0  # linear-probe footprint = field width [mm]
    frequency_mhz: float = 7.5  # centre frequency [MHz]
    gain_db: float = 0.0  # overall receive gain [dB]
    dynamic_range_db: float = 50.0  # log-compression range mapped onto 0–255 [dB]
    tissue_gray: float = 125.0  # display gray level of muscle at 0 dB [0–255]
    gray_knees: tuple[float, ...] = (40.0, 12.0)  # gray map: levels below which the slope drops [0–255]
    gray_slopes: tuple[float, ...] = (0.7, 0.35)  # gray map slope below each knee (1: no compression)
    # speckle
    speckle_scale: float = 0.85  # multiplies the log-speckle spread [factor]
    speckle_axial_mm: float = 0.11  # point-spread function, axial Gaussian sigma [mm]
    speckle_lateral_mm: float = 0.5  # point-spread function, lateral Gaussian sigma [mm]
    speckle_looks: int = 1  # incoherently compounded looks (1: pure Rayleigh) [count]
    speckle_post_mm: float = 0.1  # post-log display smoothing, Gaussian sigma [mm] (0: none)
    speckle_gamma: float = 0.25  # convexity of the gray map over the speckle range, per std (0: pure log)
    speckle_decorrelation_mm: float = 1.5  # pitch along the spine over which speckle decorrelates [mm]
    speckle_bank_size: int = 8  # independent speckle fields in the bank [count]
    fat_speckle_scale: float = 0.8  # weaker speckle in fat [factor]
    # attenuation and time-gain compensation
    attenuation_fat_db_cm_mhz: float = 0.6  # one-way attenuation in fat [dB/cm/MHz]
    attenuation_muscle_db_cm_mhz: float = 0.9  # one-way attenuation in skin and muscle [dB/cm/MHz]
    tgc_db_cm: float = 11.5  # TGC slope [dB per cm of depth]
    tgc_near_db: float = 0.0  # TGC at the skin [dB]
    # tissue echogenicity [dB relative to muscle]
    skin_db: float = 6.0  # dermis
    entry_echo_db: float = 12.0  # probe/skin interface line
    fat_db: float = -5.0  # subcutaneous fat (hypoechoic)
    fascia_db: float = 18.0  # thoracolumbar fascia echo peak above the local tissue level
    fascia_thickness_mm: float = 0.22  # fascia echo Gaussian sigma [mm]
    striation_db: float = 8.0  # peak brightness of perimysium striations in muscle
    inhomogeneity_db: float = 1.5  # tissue-fixed, millimetre-scale echogenicity variation, std [dB]
    # bone and ligaments [dB above the local tissue level]
    bone_echo_db: float = 30.0  # specular bone echo of a surface facing the probe
    bone_thickness_mm: float = 0.25  # bone echo Gaussian sigma of its leading edge [mm]
    echo_tail: float = 2.0  # trailing / leading edge width of interface echoes [factor]
    bone_tilt_exponent: float = 6.0  # echo amplitude ∝ cos^n(surface tilt)
    bone_texture_db: float = 4.0  # tissue-fixed variation of bone echoes along the surface, std [dB]
    shadow_db: float = 13.0  # acoustic shadow just below bone [dB]
    shadow_onset_mm: float = 1.5  # depth under the surface over which the shadow sets in [mm]
    shadow_deepening_db_mm: float = 0.9  # further darkening per mm deeper in the shadow [dB/mm]
    ligament_db: float = 4.0  # interspinous ligament band above muscle (gap)
    flavum_db: float = 16.0  # ligamentum flavum / posterior complex echo (gap)
    flavum_shadow_db: float = 5.0  # partial shadow of the posterior complex
    # degradations
    clutter_db: float = -3.0  # haze level at visibility 0, relative to muscle [dB]
    coupling_loss_db: float = 22.0  # signal loss at coupling 0 [dB]
    reverb_db: float = 10.0  # reverberation band level at coupling 0, relative to muscle [dB]
    reverb_depth_mm: float = 12.0  # reverberation bands fade out over this depth [mm]
    noise_floor_db: float = -27.0  # electronic noise always present, at the bottom of the image [dB]
    noise_db: float = -6.0  # added electronic noise at device_noise 1, at the bottom of the image [dB]

    @property
    def frame_size(self) -> tuple[int, int]:
        """(width, height) [px]."""
        return (self.width_px, self.height_px)

    def with_frame_size(self, width_px: int, height_px: int) -> BModeConfig:
        """The same probe rendered at another frame size [px]."""
        return replace(self, width_px=int(width_px), height_px=int(height_px))

    @classmethod
    def preset(cls, name: str) -> BModeConfig:
        """`paper`: the paper's 800×600 frame grabber; `fast`: a 256×192 frame for fast cohorts."""
        if check_option("B-mode preset", name, cls.PRESETS) == "fast":
            return cls(width_px=256, height_px=192)
        return cls()

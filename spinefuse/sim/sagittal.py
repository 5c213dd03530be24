"""Paramedian-sagittal B-mode frames for facet-joint detection (the paper's Dataset 3).

At the chosen level the robot turns the probe by 90° (its long axis along the spine) and sweeps it laterally
at 5 mm/s. A frame at lateral offset L from the midline shows, along the spine:

* near the midline (|L| ≲ half the spinous-process width): the spinous processes, bright domes with shadows,
  and the deeper interspinous gaps between them;
* between the spinous processes and the facets: the laminae, tilted lines ("sawtooth") with shadows;
* around |L| ≈ `facet_offset_mm`: the articular processes as a row of "humps" with shadows, one per
  vertebra, the facet joints as the clefts between them; brightest and most continuous exactly at the facet
  offset (a Gaussian fall-off of `facet_halfwidth_mm` either side);
* further out: the transverse processes, short deep "fingers" with shadows, over the psoas.

The ground truth is the geometry (`SagittalVertebra.facet_offset_mm`), never a per-frame score.

Geometry: the convex probe's fan is approximated by a rectangle, `depth_mm` (70 mm) deep and `width_mm`
(80 mm, about the width of a 60 mm convex probe's fan at the facets' depth) along the spine, centred on
`SagittalSection.centre_mm`; columns run caudal (left) to cranial. The
articular pillar's depth is not in the anatomy model: it is taken `facet_below_lamina_mm` (3 mm) below the
lamina depth. Speckle and the other tissue-fixed fields are indexed by the lateral offset (the sweep
direction) plus a multiple of the probe centre, so a sweep sees the same tissue drift past, and another level
sees other tissue.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spinefuse.sim.anatomy import Subject, Vertebra, cross_section
from spinefuse.sim.bmode_config import BModeConfig
from spinefuse.sim.bmode_core import F32, U8, BModeCore, EchoSurface

FACET_BELOW_LAMINA_MM = 3.0  # articular pillar below the lamina surface [mm] (estimate; see module docstring)


def sagittal_config() -> BModeConfig:
    """The paper's convex probe for the sagittal sweep: 70 mm deep, an 80 mm field along the spine (the fan's
    width at the facets' depth), 3.5 MHz (coarser speckle, lower attenuation per cm, TGC to match)."""
    return BModeConfig(
        depth_mm=70.0,
        width_mm=80.0,
        frequency_mhz=3.5,
        speckle_axial_mm=0.2,
        speckle_lateral_mm=1.0,
        speckle_post_mm=0.15,
        tgc_db_cm=6.0,
        bone_thickness_mm=0.4,
        shadow_onset_mm=2.0,
        shadow_deepening_db_mm=0.4,
    )


@dataclass(frozen=True)
class SagittalVertebra(Vertebra):
    """One vertebra in a sagittal view: `Vertebra`'s positions along the spine [mm] and lateral facet
    offset [mm], its depths below the skin under the (compressing) probe [mm], and the depth of its facet
    joints [mm]."""

    facet_depth_mm: float


@dataclass(frozen=True)
class SagittalSection:
    """What a paramedian-sagittal probe at `lateral_mm` from the midline, centred at `centre_mm` along the
    spine, images (depths below the skin under the probe, soft tissue compressed as in `cross_section`)."""

    lateral_mm: float
    centre_mm: float
    half_width_mm: float
    skin_mm: float
    fat_mm: float
    muscle_mm: float
    sacrum_end_mm: float
    sacrum_depth_mm: float
    vertebrae: tuple[SagittalVertebra, ...]


def sagittal_section(
    subject: Subject,
    centre_mm: float,
    lateral_mm: float,
    compression_mm: float = 0.0,
    *,
    half_width_mm: float = 40.0,
) -> SagittalSection:
    """The sagittal section under a probe centred at `centre_mm` along the spine, `lateral_mm` from the
    midline (either side), with tissue compressed by `compression_mm`; lists the vertebrae within reach of
    the field (centre within `half_width_mm` + one level spacing)."""
    ref = cross_section(subject, centre_mm, compression_mm)
    squeeze = (subject.fat_mm + subject.muscle_mm) - (ref.fat_mm + ref.muscle_mm)
    reach = half_width_mm + 45.0
    verts = tuple(
        SagittalVertebra(
            level=v.level,
            centre_mm=v.centre_mm,
            extent_mm=v.extent_mm,
            tip_depth_mm=max(subject.skin_mm + 1.0, v.tip_depth_mm - squeeze),
            tip_width_mm=v.tip_width_mm,
            lamina_depth_mm=max(subject.skin_mm + 2.0, v.lamina_depth_mm - squeeze),
            facet_offset_mm=v.facet_offset_mm,
            facet_depth_mm=max(subject.skin_mm + 3.0, v.lamina_depth_mm - squeeze + FACET_BELOW_LAMINA_MM),
        )
        for v in subject.vertebrae
        if abs(v.centre_mm - centre_mm) <= reach
    )
    return SagittalSection(
        lateral_mm=float(lateral_mm),
        centre_mm=float(centre_mm),
        half_width_mm=float(half_width_mm),
        skin_mm=ref.skin_mm,
        fat_mm=ref.fat_mm,
        muscle_mm=ref.muscle_mm,
        sacrum_end_mm=subject.sacrum_end_mm,
        sacrum_depth_mm=ref.sacrum_depth_mm,
        vertebrae=verts,
    )


def _band(u: F32, half: float, edge: float) -> F32:
    """1 for |u| ≤ half, falling linearly to 0 at half + edge."""
    return np.clip((half + edge - np.abs(u)) / max(edge, 1e-6), 0.0, 1.0).astype(np.float32)


class SagittalRenderer(BModeCore):
    """Renders paramedian-sagittal frames (height_px × width_px, uint8) from `SagittalSection`s; configure it
    with `sagittal_config()` (or a variant of it). Same speckle, layers, shadows and degradations as the
    transverse `BModeRenderer`."""

    #: lateral fall-off (Gaussian sigma) of the facet humps' visibility about the facet offset [mm]
    facet_halfwidth_mm = 2.5

    def __init__(self, config: BModeConfig | None = None, seed: int = 0) -> None:
        super().__init__(config if config is not None else sagittal_config(), seed)

    def render(
        self,
        section: SagittalSection,
        *,
        visibility: float = 1.0,
        coupling: float = 1.0,
        device_noise: float = 0.0,
    ) -> U8:
        """One frame of `section`; `visibility`, `coupling`, `device_noise` as in `BModeRenderer.render`."""
        vis = min(1.0, max(0.0, float(visibility)))
        lat = abs(section.lateral_mm)
        s = (section.centre_mm + self._x).astype(np.float32)  # position along the spine of each column [mm]

        def anatomy(img: F32, shade: F32, net: F32) -> None:
            for surf in self._surfaces(section, s, lat, vis, net):
                self._add_surface(img, shade, surf)

        fascia = np.full(self._wc, section.skin_mm + section.fat_mm, np.float32)
        key = section.lateral_mm + 10.0 * section.centre_mm
        return self._compose(
            key, section.skin_mm, section.fat_mm, fascia, anatomy, vis, coupling, device_noise
        )

    def _surfaces(
        self, sec: SagittalSection, s: F32, lat: float, vis: float, net: F32
    ) -> list[EchoSurface | None]:
        cfg = self.config
        echo = cfg.bone_echo_db * (0.15 + 0.85 * vis)
        shadow = cfg.shadow_db * (0.3 + 0.7 * vis)
        sigma, tail = cfg.bone_thickness_mm, cfg.echo_tail
        n = s.shape[0]
        out: list[EchoSurface | None] = []
        # sacrum: a broad plate at any lateral offset within the sacrum's width
        if float(s.min()) < sec.sacrum_end_mm and lat < 40.0:
            w = np.clip((sec.sacrum_end_mm - s) / 2.0, 0.0, 1.0).astype(np.float32)
            depth = sec.sacrum_depth_mm + 0.15 * (sec.sacrum_end_mm - s) + 0.1 * lat
            out.append(self._surface(depth, w, echo, shadow, net, sigma, tail))
        if not sec.vertebrae:
            return out
        sp_d, sp_w = np.zeros(n, np.float32), np.zeros(n, np.float32)
        la_d, la_w = np.zeros(n, np.float32), np.zeros(n, np.float32)
        fa_d, fa_w = np.zeros(n, np.float32), np.zeros(n, np.float32)
        tp_d, tp_w = np.zeros(n, np.float32), np.zeros(n, np.float32)
        verts = sec.vertebrae
        spacing = float(np.median(np.diff([v.centre_mm for v in verts]))) if len(verts) > 1 else 36.0
        for v in verts:
            u = s - v.centre_mm
            half_w = 0.5 * v.tip_width_mm
            off = v.facet_offset_mm
            # spinous process: its tip's extent along the spine, only within its width of the midline
            w_sp = float(np.clip((half_w + 2.0 - lat) / 2.0, 0.0, 1.0))
            if w_sp > 0.0:
                m = _band(u, 0.5 * v.extent_mm, 1.0) * w_sp
                d = v.tip_depth_mm + 3.0 * (u / (0.5 * v.extent_mm)) ** 2
                sp_d, sp_w = np.where(m > sp_w, d, sp_d), np.maximum(sp_w, m)
            # laminae between the spinous process and the facets: tilted plates, deeper cranially
            w_la = float(np.clip(min(lat - half_w, off - 4.0 - lat) / 2.0 + 0.5, 0.0, 1.0))
            if w_la > 0.0:
                m = _band(u, 0.5 * v.extent_mm + 3.0, 1.5) * w_la
                d = v.lamina_depth_mm + 0.25 * u
                la_d, la_w = np.where(m > la_w, d, la_d), np.maximum(la_w, m)
            # articular processes: one hump per vertebra, the joints as clefts between neighbours
            w_fa = float(np.exp(-0.5 * ((lat - off) / self.facet_halfwidth_mm) ** 2))
            if w_fa > 0.02:
                half = 0.5 * spacing * (0.55 + 0.3 * w_fa)
                m = _band(u, half - 1.0, 1.5) * w_fa
                d = v.facet_depth_mm + 4.0 * (u / half) ** 2
                fa_d, fa_w = np.where(m > fa_w, d, fa_d), np.maximum(fa_w, m)
            # transverse processes: short deep fingers lateral to the facets
            w_tp = float(np.clip((lat - off - 5.0) / 3.0, 0.0, 1.0))
            if w_tp > 0.0:
                m = _band(u, 5.0, 1.5) * w_tp
                d = v.facet_depth_mm + 9.0 + 0.5 * (u / 5.0) ** 2
                tp_d, tp_w = np.where(m > tp_w, d, tp_d), np.maximum(tp_w, m)
        for d, w, e in ((sp_d, sp_w, echo), (la_d, la_w, echo - 4.0), (fa_d, fa_w, echo), (tp_d, tp_w, echo)):
            if float(w.max()) > 0.02:
                # where a class is absent its depth is set to its mean, so that edges do not read as tilt
                filled = np.where(w > 0.02, d, float(d[w > 0.02].mean())).astype(np.float32)
                out.append(self._surface(filled, w, e, shadow, net, sigma, tail))
        return out

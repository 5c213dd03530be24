"""Transverse B-mode frames of the lumbar spine, rendered from the geometry of a `CrossSection`.

Nothing is drawn from the label: a frame follows from the section's depths and widths alone. The frame is
composed as every B-mode view composes it (`sim.bmode_core`: layers, attenuation and TGC, speckle, shadows,
degradations, the gray map); what the transverse view adds is its anatomy:

* vertebra: spinous-process tip (a dome), laminae, articular processes, all shadowing; the steep sides of a
  spinous process tilt away from the beam and hardly echo;
* gap: no superficial bone, the interspinous ligament (hyperechoic midline band), the ligamentum flavum /
  posterior complex and the articular processes at about lamina depth, the anterior complex deeper when in
  view;
* sacrum: a broad flat plate;
* `tip_presence` blends vertebra and gap over the edges of a spinous process.

Pixels are not square at the paper's 800×600 over 38 mm × 40 mm: 21 px/mm laterally, 15 px/mm axially.
Columns run from the probe's left (−x) to its right (+x), rows from the skin down.
"""

from __future__ import annotations

import numpy as np

from spinefuse.errors import InputError
from spinefuse.sim.anatomy import CrossSection
from spinefuse.sim.bmode_config import BModeConfig
from spinefuse.sim.bmode_core import F32, U8, BModeCore, EchoSurface


def _taper(ax: F32, lo: float, hi: float, edge_mm: float) -> F32:
    """Weight 1 on [lo, hi] of |x| [mm], falling linearly to 0 over `edge_mm` outside it."""
    if lo <= 0.0:
        return np.interp(ax, [hi, hi + edge_mm], [1.0, 0.0]).astype(np.float32)
    return np.interp(ax, [lo - edge_mm, lo, hi, hi + edge_mm], [0.0, 1.0, 1.0, 0.0]).astype(np.float32)


class BModeRenderer(BModeCore):
    """Renders transverse B-mode frames (height_px × width_px, uint8) from `CrossSection`s (see the module
    docstring); columns run from the probe's left (−x) to its right (+x) across the spine."""

    def __init__(self, config: BModeConfig | None = None, seed: int = 0) -> None:
        super().__init__(config, seed)
        self._fascia_bulge = (0.8 * np.exp(-0.5 * (self._x / 7.0) ** 2)).astype(np.float32)
        self._ligament_band = np.exp(-0.5 * (self._x / 1.3) ** 2).astype(np.float32)

    # ------------------------------------------------------------------ per frame: anatomy
    def _arch(self, sec: CrossSection, strength: float, vis: float, net: F32) -> EchoSurface | None:
        """Vertebra: the spinous-process tip (a dome at `tip_depth_mm`, `tip_width_mm` wide), its sides
        dropping almost vertically (tilted away from the beam: little echo, but shadowing), the laminae
        sloping down to the articular processes at ±`lamina_offset_mm` around `lamina_depth_mm`; a full
        shadow beneath."""
        cfg = self.config
        half = 0.5 * sec.tip_width_mm
        off = sec.lamina_offset_mm
        lam = sec.lamina_depth_mm
        tip = sec.tip_depth_mm
        base = half + 1.5  # the spinous process is a narrow plate
        lam_in = max(base + 1.5, 0.45 * off)
        u = np.linspace(0.0, 1.0, 6)
        knots = [*(half * u), base, lam_in, off, off + 3.0, off + 8.0]
        depths = [*(tip + 1.5 * u**2), lam - 2.0, lam - 1.5, lam + 1.0, lam + 0.3, lam + 6.0]
        depth = np.interp(self._ax, knots, depths)
        weight = _taper(self._ax, 0.0, off + 8.0, 1.5) * strength
        echo = cfg.bone_echo_db * (0.15 + 0.85 * vis)
        shadow = cfg.shadow_db * (0.3 + 0.7 * vis)
        return self._surface(depth, weight, echo, shadow, net, cfg.bone_thickness_mm, cfg.echo_tail)

    def _interlaminar(self, sec: CrossSection, strength: float, vis: float, net: F32) -> EchoSurface | None:
        """Gap: no superficial bone; the ligamentum flavum / posterior complex across the midline window a
        little deeper than the laminae (partial shadow), the articular processes at ±`lamina_offset_mm`."""
        cfg = self.config
        ax = self._ax
        off = sec.lamina_offset_mm
        lam = sec.lamina_depth_mm
        if lam - 2.0 > cfg.depth_mm:
            return None
        win = max(3.0, 0.45 * off - 1.0)
        flavum = _taper(ax, 0.0, win, 1.0)
        facet = _taper(ax, off - 3.0, off + 4.0, 1.5)
        bone = facet >= flavum
        depth = np.where(bone, lam - 0.5 + 0.12 * (ax - off) ** 2, lam + 2.0 + 0.02 * ax * ax)
        echo = np.where(bone, cfg.bone_echo_db * (0.15 + 0.85 * vis), cfg.flavum_db * (0.4 + 0.6 * vis))
        shadow = np.where(bone, cfg.shadow_db * (0.3 + 0.7 * vis), cfg.flavum_shadow_db)
        weight = np.maximum(flavum, facet) * strength
        return self._surface(depth, weight, echo, shadow, net, 0.35, cfg.echo_tail)

    def _anterior(self, sec: CrossSection, strength: float, vis: float, net: F32) -> EchoSurface | None:
        """Gap: the anterior complex (posterior wall of the vertebral body), deep in the midline window."""
        cfg = self.config
        depth0 = sec.lamina_depth_mm + 14.0
        if depth0 - 1.0 > cfg.depth_mm:
            return None
        win = max(3.0, 0.45 * sec.lamina_offset_mm - 1.0)
        weight = _taper(self._ax, 0.0, win - 1.0, 1.5) * strength
        depth = depth0 + 0.03 * self._ax**2
        return self._surface(
            depth, weight, cfg.bone_echo_db * (0.1 + 0.7 * vis), cfg.shadow_db, net, 0.4, cfg.echo_tail
        )

    def _sacrum(self, sec: CrossSection, vis: float, net: F32) -> EchoSurface | None:
        """Sacrum: a broad, nearly flat bony plate at `sacrum_depth_mm`, a low median crest; shadow below."""
        cfg = self.config
        ax = self._ax
        depth = sec.sacrum_depth_mm + 0.008 * ax**2 - 1.2 * np.exp(-0.5 * (ax / 2.0) ** 2)
        weight = _taper(ax, 0.0, 17.0, 2.0)
        echo = cfg.bone_echo_db * (0.15 + 0.85 * vis)
        shadow = cfg.shadow_db * (0.3 + 0.7 * vis)
        return self._surface(depth, weight, echo, shadow, net, cfg.bone_thickness_mm, cfg.echo_tail)

    def _ligament(self, img: F32, sec: CrossSection, strength: float) -> None:
        """Gap: the supraspinous / interspinous ligament as a hyperechoic midline band down to the laminae."""
        r0 = min(self._h, int((sec.skin_mm + sec.fat_mm) * self._px_z))
        r1 = min(self._h, int(min(self.config.depth_mm, sec.lamina_depth_mm + 1.0) * self._px_z))
        cols = np.flatnonzero(self._ligament_band > 0.05)
        if r1 <= r0 or cols.size == 0:
            return
        c0, c1 = int(cols[0]), int(cols[-1]) + 1
        rows = np.ones(r1 - r0, np.float32)
        rows[: max(1, int(2.0 * self._px_z))] = 2.0  # the supraspinous part under the fascia is brighter
        gain = self._k * self.config.ligament_db * strength
        img[r0:r1, c0:c1] += (gain * rows)[:, None] * self._ligament_band[None, c0:c1]

    def render(
        self,
        section: CrossSection,
        *,
        visibility: float = 1.0,
        coupling: float = 1.0,
        device_noise: float = 0.0,
    ) -> U8:
        """One frame (height_px × width_px, uint8) of `section`.

        `visibility` in [0, 1] scales bone-echo contrast and shadow depth and adds haze (1: clear);
        `coupling` in [0, 1] is the gel contact (1: good; lower darkens the frame, more on one side of the
        footprint, and raises reverberation bands near the skin); `device_noise` ≥ 0 adds electronic noise
        that changes from frame to frame (1: at `noise_db` at the bottom of the frame).
        """
        if section.kind not in ("vertebra", "gap", "sacrum"):
            raise InputError(f"unknown cross-section kind {section.kind!r} (vertebra, gap or sacrum)")
        vis = min(1.0, max(0.0, float(visibility)))

        def anatomy(img: F32, shade: F32, net: F32) -> None:
            if section.kind == "sacrum":
                self._add_surface(img, shade, self._sacrum(section, vis, net))
                return
            p = min(1.0, max(0.0, float(section.tip_presence))) if section.kind == "vertebra" else 0.0
            if p < 1.0:
                self._ligament(img, section, 1.0 - p)
                self._add_surface(img, shade, self._interlaminar(section, 1.0 - p, vis, net))
                self._add_surface(img, shade, self._anterior(section, 1.0 - p, vis, net))
            if p > 0.0:
                self._add_surface(img, shade, self._arch(section, p, vis, net))

        fascia = (section.skin_mm + section.fat_mm) + self._fascia_bulge
        return self._compose(
            section.s_mm, section.skin_mm, section.fat_mm, fascia, anatomy, vis, coupling, device_noise
        )

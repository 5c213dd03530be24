"""What every B-mode view shares: echoing surfaces with their shadows, and the composition of a frame.

A frame is built in the log (display) domain, which is what a scanner shows after envelope detection and log
compression: every multiplicative effect on the echo amplitude becomes an additive term in dB, so a frame is
a sum of cheap terms and a few maxima (a bright echo dominates the speckle it sits in):

* tissue echogenicity per layer: skin bright, fat hypoechoic with weaker speckle, paraspinal muscle with
  sparse bright striations and millimetre-scale variation; the thoracolumbar fascia between fat and muscle;
* round-trip attenuation 2·α·f·z with α per tissue [dB/cm/MHz], partly undone by a linear TGC [dB/cm];
* bone and ligament interfaces as specular echoes along a surface depth b(x) per image column, weaker where
  the surface tilts away from the beam (amplitude ∝ cos^n of the tilt), with an acoustic shadow below: a
  drop of `shadow_db` reached within `shadow_onset_mm` under the surface, deepening by
  `shadow_deepening_db_mm` further down; a shadow dims everything beneath it (the views say which surfaces);
* speckle (`sim.speckle`), added in dB, i.e. multiplicative in amplitude;
* degradations: haze that fills the shadows (`visibility`), coupling loss, a lateral contact loss and
  reverberation bands near the skin (`coupling`), electronic noise amplified by TGC (always a faint floor;
  `device_noise` adds noise that changes from frame to frame);
* a piecewise-linear gray map compressing the lowest levels (`gray_knees`, `gray_slopes`), then 0–255.

Tissue texture, haze and the texture of bone echoes are laid along the sweep as the speckle is
(tissue-fixed); electronic noise is drawn anew for each frame.

Speed: the structure is computed at half the lateral resolution for frames at least 400 px wide (broadcast
onto pixel pairs) and shadows at half the axial resolution for frames at least 300 px high; speckle, noise
and the gray map are full resolution.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from spinefuse.errors import InputError
from spinefuse.sim.bmode_config import BModeConfig
from spinefuse.sim.speckle import AlongSpine, Sampling, clutter_bank, smooth_noise, speckle_bank, tissue_bank

from ..arrays import Float32Array

F32 = Float32Array
U8 = npt.NDArray[np.uint8]

_DB_GAUSS = 10.0 / math.log(10.0)  # a Gaussian amplitude exp(-u²/2) is -_DB_GAUSS·u² dB


@dataclass(frozen=True)
class EchoSurface:
    """Echoing interfaces along image columns c0:c1: depth [mm] (1e6 where absent), echo peak [gray],
    shadow [gray]."""

    c0: int
    c1: int
    depth_mm: F32
    peak: F32
    shadow: F32
    sigma_mm: float  # Gaussian sigma of the leading edge [mm]
    tail: float  # trailing / leading edge width [factor]


class BModeCore:
    """What every B-mode view shares: the random banks, the layer profiles, echoing surfaces with shadows, and
    the composition of a frame (speckle, noise, gray map). Columns are positions `x` [mm] across the field,
    centred on the probe; the views subclass it with their anatomy.

    Construct once and reuse: the constructor builds the speckle, tissue-texture, clutter and bone-texture
    banks (~0.3 s at 800×600, ~50 ms at 256×192). Every random draw comes from `np.random.default_rng(seed)`,
    so the same seed and the same sequence of calls give byte-identical frames.
    """

    def __init__(self, config: BModeConfig | None = None, seed: int = 0) -> None:
        cfg = config if config is not None else BModeConfig()
        if cfg.width_px < 8 or cfg.height_px < 8:
            raise InputError(f"frame size {cfg.frame_size} is too small (at least 8×8 px)")
        if cfg.depth_mm <= 0 or cfg.width_mm <= 0 or cfg.dynamic_range_db <= 0:
            raise InputError("depth_mm, width_mm and dynamic_range_db must be positive")
        self.config = cfg
        self._rng = np.random.default_rng(seed)
        h, w = cfg.height_px, cfg.width_px
        self._pair = 2 if (w >= 400 and w % 2 == 0) else 1
        wc = w // self._pair
        self._h, self._w, self._wc = h, w, wc
        self._k = 255.0 / cfg.dynamic_range_db  # gray levels per dB
        self._px_z = h / cfg.depth_mm  # rows per mm
        self._px_x = w / cfg.width_mm  # full-resolution columns per mm
        self._dx = cfg.width_mm / wc  # structure column pitch [mm]
        self._z = ((np.arange(h, dtype=np.float32) + 0.5) / self._px_z).astype(np.float32)
        self._x = ((np.arange(wc, dtype=np.float32) + 0.5) * self._dx - cfg.width_mm / 2).astype(np.float32)
        self._ax = np.abs(self._x)
        pad = max(16, h // 4)
        rng = self._rng
        sampling = Sampling(self._px_z, self._px_x, self._dx, self._k)
        speckle = speckle_bank(rng, cfg, max(2, cfg.speckle_bank_size), h + pad, w, sampling)
        self._speckle = AlongSpine(rng, speckle, h, cfg.speckle_decorrelation_mm)
        self._tissue = AlongSpine(rng, tissue_bank(rng, cfg, 6, h + pad, wc, sampling), h, 4.0)
        self._clutter = AlongSpine(rng, clutter_bank(rng, 6, h + pad, wc, sampling), h, 3.0)
        # bone-echo texture along (s, x): rows every 0.5 mm along the spine, smooth over ~1.5 mm laterally
        self._tex_pitch_mm = 0.5
        tex_sigma = (1.5 / self._tex_pitch_mm, 1.2 / self._dx)
        self._bone_tex = (cfg.bone_texture_db * self._k) * smooth_noise(rng, 2048, wc, tex_sigma)
        self._bone_jitter = 0.35 * smooth_noise(rng, 2048, wc, (2.0 / self._tex_pitch_mm, 2.5 / self._dx))
        self._tex: tuple[F32, F32] = (self._bone_tex[0], self._bone_jitter[0])  # of the frame being rendered
        # the side of the footprint that loses contact first when coupling is poor
        self._loose_side = 1.0 if rng.random() < 0.5 else -1.0
        self._buf_a = np.empty((h, w), np.float32)
        self._buf_b = np.empty((h, w), np.float32)
        self._no_shadow = np.zeros(wc, np.float32)
        self._shade_step = 2 if (h >= 300 and h % 2 == 0) else 1  # image rows per shadow row
        self._z_shade = self._z.reshape(-1, self._shade_step).mean(axis=1).astype(np.float32)
        # the gray map's lines y = a·x + b below each knee, continuous at the knees
        lines, y_knee, x_prev, a_prev = [], 0.0, 0.0, 1.0
        for i, (knee, slope) in enumerate(zip(cfg.gray_knees, cfg.gray_slopes, strict=True)):
            y_knee = knee if i == 0 else y_knee + a_prev * (knee - x_prev)
            lines.append((float(slope), float(y_knee - slope * knee)))
            x_prev, a_prev = knee, slope
        self._gray_lines: tuple[tuple[float, float], ...] = tuple(lines)

    # ------------------------------------------------------------------ per frame: 1-D profiles
    def _rows(self, skin_mm: float, fat_mm: float, coupling: float) -> tuple[F32, F32]:
        """Per row: tissue level [gray] and net depth gain TGC − attenuation [dB]."""
        cfg = self.config
        z = self._z
        in_fat = (z >= skin_mm) & (z < skin_mm + fat_mm)
        alpha = np.where(in_fat, cfg.attenuation_fat_db_cm_mhz, cfg.attenuation_muscle_db_cm_mhz)
        atten = (0.2 * cfg.frequency_mhz / self._px_z) * (np.cumsum(alpha) - 0.5 * alpha)
        net = cfg.tgc_near_db + cfg.tgc_db_cm * (z / 10.0) - atten
        echo = np.where(in_fat, cfg.fat_db, np.where(z < skin_mm, cfg.skin_db, 0.0))
        echo = np.maximum(echo, cfg.entry_echo_db - _DB_GAUSS * (z / 0.2) ** 2)
        level = echo + net + cfg.gain_db - (1.0 - coupling) * cfg.coupling_loss_db
        if coupling < 1.0:
            # reverberation between the probe face and the skin: bands at multiples of the skin echo depth,
            # fading with depth, rising above the tissue as contact worsens
            period = max(1.2, skin_mm + 0.6)
            phase = np.mod(z, period) - 0.5 * period
            bands = (
                cfg.reverb_db
                - 14.0 * coupling
                - _DB_GAUSS * (phase / 0.3) ** 2
                - 20.0 * (z / cfg.reverb_depth_mm) ** 2
            )
            level = np.maximum(level, bands + cfg.gain_db)
        gray = cfg.tissue_gray + self._k * level
        return gray.astype(np.float32), net.astype(np.float32)

    def _texture(self, s_mm: float) -> tuple[F32, F32]:
        """Tissue-fixed bone-echo variation [gray] and surface jitter [mm] along the columns at `s_mm`."""
        u = s_mm / self._tex_pitch_mm
        j = math.floor(u)
        f = u - j
        n = self._bone_tex.shape[0]
        a, b = j % n, (j + 1) % n
        tex = (1.0 - f) * self._bone_tex[a] + f * self._bone_tex[b]
        jit = (1.0 - f) * self._bone_jitter[a] + f * self._bone_jitter[b]
        return tex.astype(np.float32), jit.astype(np.float32)

    def _surface(
        self,
        depth: npt.NDArray[np.floating],
        weight: npt.NDArray[np.floating],
        echo_db: float | npt.NDArray[np.floating],
        shadow_db: float | npt.NDArray[np.floating],
        net: F32,
        sigma_mm: float,
        tail: float,
    ) -> EchoSurface | None:
        """A surface from its depth [mm], presence weight [0, 1], echo and shadow [dB] per column; the echo
        loses 20·log10(cos^n θ) where the surface tilts by θ (tan θ = slope of the depth)."""
        cols = np.flatnonzero(weight > 0.02)
        if cols.size == 0:
            return None
        c0, c1 = int(cols[0]), int(cols[-1]) + 1
        tex, jit = self._tex
        d = depth[c0:c1] + jit[c0:c1]
        w = weight[c0:c1]
        if d.size > 2:
            slope = np.empty_like(d)
            slope[1:-1] = (d[2:] - d[:-2]) * (0.5 / self._dx)
            slope[0], slope[-1] = slope[1], slope[-2]
            tilt_db = (-10.0 * self.config.bone_tilt_exponent) * np.log10(1.0 + slope * slope)
        else:
            tilt_db = np.zeros_like(d)
        ech = echo_db[c0:c1] if isinstance(echo_db, np.ndarray) else echo_db
        shd = shadow_db[c0:c1] if isinstance(shadow_db, np.ndarray) else shadow_db
        idx = np.clip((d * self._px_z).astype(np.int64), 0, self._h - 1)
        contrast = net[idx] + ech + tilt_db + 20.0 * np.log10(np.maximum(w, 1e-3))
        peak = (self.config.tissue_gray + self._k * (contrast + self.config.gain_db)) + tex[c0:c1]
        d = np.where(w > 0.02, d, 1e6)
        return EchoSurface(
            c0,
            c1,
            d.astype(np.float32),
            peak.astype(np.float32),
            (self._k * shd * w).astype(np.float32),
            sigma_mm,
            tail,
        )

    def _add_surface(self, img: F32, shade: F32, surf: EchoSurface | None) -> None:
        """Echo: the maximum with a Gaussian (a parabola in dB) about the surface; its shadow into `shade`."""
        if surf is None:
            return
        cfg = self.config
        c0, c1, b = surf.c0, surf.c1, surf.depth_mm
        top = float(b.min())
        if top > cfg.depth_mm + 4.0 * surf.sigma_mm:
            return
        reach = 4.0 * surf.sigma_mm
        r0 = max(0, int((top - reach) * self._px_z))
        bottom = float(np.max(np.where(b < 1e5, b, top)))
        r1 = min(self._h, int((bottom + surf.tail * reach) * self._px_z) + 2)
        if r1 > r0:
            # a sharp leading edge, a longer trailing edge (pulse ring-down, rough bone surface)
            d = self._z[r0:r1, None] - b[None, :]
            d *= np.where(
                d < 0.0, np.float32(1.0 / surf.sigma_mm), np.float32(1.0 / (surf.tail * surf.sigma_mm))
            )
            np.square(d, out=d)
            d *= -0.5 * _DB_GAUSS * self._k
            d += surf.peak[None, :]
            np.maximum(img[r0:r1, c0:c1], d, out=img[r0:r1, c0:c1])
        # shadows are smooth in depth: `shade` has `_shade_step` image rows per row
        r0 = max(0, int(top * self._px_z) // self._shade_step)
        if r0 >= shade.shape[0] or float(surf.shadow.max()) <= 0.0:
            return
        onset = cfg.shadow_onset_mm
        ratio = min(1.0, cfg.shadow_deepening_db_mm * onset / max(cfg.shadow_db, 1e-6))
        t = self._z_shade[r0:, None] - b[None, :]
        t *= 1.0 / onset
        # 0 above the surface, 1 after the onset, then deepening slowly with depth
        u = t * ratio
        u += 1.0 - ratio
        np.minimum(t, u, out=t)
        np.maximum(t, 0.0, out=t)
        t *= surf.shadow[None, :]
        shade[r0:, c0:c1] += t

    def _compose(
        self,
        key_mm: float,
        skin_mm: float,
        fat_mm: float,
        fascia_mm: F32,
        anatomy: Callable[[F32, F32, F32], None],
        visibility: float,
        coupling: float,
        device_noise: float,
    ) -> U8:
        """A frame: layers, fascia at depth `fascia_mm` per column, whatever `anatomy(img, shade, net)` adds
        (echoes into the structure image, shadows into `shade`, both in gray levels), haze, coupling loss,
        noise floor, speckle, electronic noise and the gray map. `key_mm` indexes the tissue-fixed fields
        (the probe's position along its sweep)."""
        cfg = self.config
        vis = min(1.0, max(0.0, float(visibility)))
        cpl = min(1.0, max(0.0, float(coupling)))
        noise = max(0.0, float(device_noise))
        h, wc, k = self._h, self._wc, self._k
        rows, net = self._rows(skin_mm, fat_mm, cpl)
        self._tex = self._texture(key_mm)

        # structure at (h, wc): layers + tissue texture (tissue-fixed along the sweep)
        img = np.empty((h, wc), np.float32)
        ta, tb, wa, wb = self._tissue.at(key_mm)
        np.multiply(ta, wa, out=img)
        img += tb * wb
        img += rows[:, None]
        shade = np.zeros((h // self._shade_step, wc), np.float32)
        # thoracolumbar fascia: a bright line, no shadow
        fascia = fascia_mm + 0.3 * self._tex[1]
        idx = np.clip((fascia * self._px_z).astype(np.int64), 0, h - 1)
        fascia_peak = cfg.tissue_gray + k * (net[idx] + cfg.gain_db + cfg.fascia_db) + 0.5 * self._tex[0]
        self._add_surface(
            img,
            shade,
            EchoSurface(
                0, wc, fascia, fascia_peak.astype(np.float32), self._no_shadow, cfg.fascia_thickness_mm, 1.2
            ),
        )
        anatomy(img, shade, net)
        img.reshape(h // self._shade_step, self._shade_step, wc)[...] -= shade[:, None, :]
        if vis < 1.0:
            # haze from aberration and off-axis scatter in thick tissue: tissue-fixed, it fills the shadows
            ca, cb, wa, wb = self._clutter.at(key_mm)
            haze_db = cfg.clutter_db - 30.0 * vis - (1.0 - cpl) * cfg.coupling_loss_db + cfg.gain_db
            r_c = min(h, max(0, int(skin_mm * self._px_z)))
            haze = ca[r_c:] * wa
            haze += cb[r_c:] * wb
            haze += (cfg.tissue_gray + k * (haze_db + net[r_c:]))[:, None]
            np.maximum(img[r_c:], haze, out=img[r_c:])
        if cpl < 1.0:
            lateral = np.clip(0.5 + self._loose_side * self._x / cfg.width_mm, 0.0, 1.0) ** 2
            img -= (k * (1.0 - cpl) * 0.5 * cfg.coupling_loss_db * lateral).astype(np.float32)[None, :]
        # the electronic noise floor, amplified by the TGC (its texture comes from the speckle added below)
        tgc_rel = cfg.tgc_db_cm * (self._z - cfg.depth_mm) / 10.0
        np.maximum(
            img, (cfg.tissue_gray + k * (cfg.noise_floor_db + tgc_rel + cfg.gain_db))[:, None], out=img
        )

        # full resolution: tissue-fixed speckle (two blended fields) on the structure
        la, lb, wa, wb = self._speckle.at(key_mm)
        out, tmp = self._buf_a, self._buf_b
        np.multiply(la, wa, out=out)
        np.multiply(lb, wb, out=tmp)
        out += tmp
        r0 = min(h, max(0, int(skin_mm * self._px_z)))
        r1 = min(h, max(r0, int((skin_mm + fat_mm) * self._px_z)))
        if r1 > r0 and cfg.fat_speckle_scale != 1.0:
            out[r0:r1] *= cfg.fat_speckle_scale
        pairs = out.reshape(h, wc, self._pair)
        for i in range(self._pair):  # one contiguous pass per pixel of a pair: far faster than broadcasting
            pairs[:, :, i] += img
        if noise > 0.0:
            # electronic noise, new in every frame: a random crop of the speckle bank (the same grain)
            bank = self._speckle.bank
            j = int(self._rng.integers(0, bank.shape[0]))
            oy = int(self._rng.integers(0, bank.shape[1] - h + 1))
            level = cfg.tissue_gray + k * (cfg.noise_db + 20.0 * math.log10(noise) + tgc_rel + cfg.gain_db)
            np.add(bank[j, oy : oy + h], level.astype(np.float32)[:, None], out=tmp)
            np.maximum(out, tmp, out=out)
        # gray map: low levels compressed below the knees (piecewise linear and convex there, as scanners'
        # gray maps are): the maximum of the identity and the lines below the knees
        for a, b in self._gray_lines:
            np.multiply(out, a, out=tmp)
            tmp += b
            np.maximum(out, tmp, out=out)
        np.clip(out, 0.0, 255.0, out=out)
        return out.astype(np.uint8)

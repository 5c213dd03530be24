"""Transverse B-mode frames of the lumbar spine, rendered from the geometry of a `CrossSection`.

Nothing is drawn from the label: a frame follows from the section's depths and widths alone. It is built in
the log (display) domain, which is what a scanner shows after envelope detection and log compression: every
multiplicative effect on the echo amplitude becomes an additive term in dB, so a frame is a sum of cheap
terms and a few maxima (a bright echo dominates the speckle it sits in):

* tissue echogenicity per layer: skin bright, fat hypoechoic with weaker speckle, paraspinal muscle with
  sparse bright striations and millimetre-scale variation; the thoracolumbar fascia between fat and muscle;
* round-trip attenuation 2·α·f·z with α per tissue [dB/cm/MHz], partly undone by a linear TGC [dB/cm];
* bone and ligament interfaces as specular echoes along a surface depth b(x) per image column, weaker where
  the surface tilts away from the beam (amplitude ∝ cos^n of the tilt; the steep sides of a spinous process
  hardly echo), with an acoustic shadow below: a drop of `shadow_db` reached within `shadow_onset_mm` under
  the surface, deepening by `shadow_deepening_db_mm` further down; a shadow dims everything beneath it;
* vertebra: spinous-process tip (a dome), laminae, articular processes, all shadowing; gap: no superficial
  bone, the interspinous ligament (hyperechoic midline band), the ligamentum flavum / posterior complex and
  the articular processes at about lamina depth, the anterior complex deeper when in view; sacrum: a broad
  flat plate; `tip_presence` blends vertebra and gap over the edges of a spinous process;
* speckle: the log of Rayleigh-distributed envelope (a complex Gaussian field filtered by the point-spread
  function, sizes in mm), added in dB, i.e. multiplicative in amplitude; lightly smoothed and shaped by a
  slightly convex gray map over its range, which gives the bright grains and the symmetric histogram of real
  scanners' speckle;
* degradations: haze that fills the shadows (`visibility`), coupling loss, a lateral contact loss and
  reverberation bands near the skin (`coupling`), electronic noise amplified by TGC (always a faint floor;
  `device_noise` adds noise that changes from frame to frame);
* a piecewise-linear gray map compressing the lowest levels (`gray_knees`, `gray_slopes`), then 0–255.

Speckle along the spine: the same tissue gives the same speckle. A bank of independent speckle fields is laid
along `s_mm` at a pitch of `speckle_decorrelation_mm` (about the elevational beam width); a frame at `s`
blends the two fields of its segment with weights cos(πf/2), sin(πf/2) (f: its fraction of the segment), which
keeps the speckle variance constant. Averaged over positions, the speckle of frames 0.5 mm apart correlates
at ~0.88, 1 mm at ~0.6, 1.5 mm at ~0.35, 3 mm at ~0.05 (default pitch). Each segment draws its bank slot
and a crop offset once, from the seed, so the pattern does not repeat visibly along a scan. Tissue texture,
haze and the texture of bone echoes are laid along `s` the same way (tissue-fixed); electronic noise is drawn
anew for each frame.

Speed: the structure is computed at half the lateral resolution for frames at least 400 px wide (broadcast
onto pixel pairs) and shadows at half the axial resolution for frames at least 300 px high; speckle, noise
and the gray map are full resolution. Pixels are not square at the paper's 800×600 over 38 mm × 40 mm:
21 px/mm laterally, 15 px/mm axially. Columns run from the probe's left (−x) to its right (+x), rows from
the skin down.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from spinefuse.checks import check_option
from spinefuse.config import Config
from spinefuse.errors import InputError
from spinefuse.sim.anatomy import CrossSection

F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]

_DB_GAUSS = 10.0 / math.log(10.0)  # a Gaussian amplitude exp(-u²/2) is -_DB_GAUSS·u² dB
_N_SEGMENTS = 4096  # segments along the spine before the tissue-fixed layouts wrap around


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


def _taper(ax: F32, lo: float, hi: float, edge_mm: float) -> F32:
    """Weight 1 on [lo, hi] of |x| [mm], falling linearly to 0 over `edge_mm` outside it."""
    if lo <= 0.0:
        return np.interp(ax, [hi, hi + edge_mm], [1.0, 0.0]).astype(np.float32)
    return np.interp(ax, [lo - edge_mm, lo, hi, hi + edge_mm], [0.0, 1.0, 1.0, 0.0]).astype(np.float32)


def _gaussian_transfer(rows: int, cols: int, sigma_rc: tuple[float, float]) -> F32:
    """Frequency response (rows × cols, FFT order) of a Gaussian blur of sigma (rows, cols) [px]."""
    fr = np.fft.fftfreq(rows).astype(np.float32)
    fc = np.fft.fftfreq(cols).astype(np.float32)
    tr = np.exp(-2.0 * (np.pi * sigma_rc[0] * fr) ** 2)
    tc = np.exp(-2.0 * (np.pi * sigma_rc[1] * fc) ** 2)
    return np.asarray(tr[:, None] * tc[None, :], dtype=np.float32)


def _blur(field: F32, sigma_rc: tuple[float, float]) -> F32:
    """Periodic Gaussian blur of a real 2-D field with sigma (rows, cols) [px]."""
    import scipy.fft as sfft  # imported on first use: `spinefuse --help` lists the families of this package

    rows, cols = field.shape
    tf = _gaussian_transfer(rows, cols, sigma_rc)[:, : cols // 2 + 1]
    return np.asarray(sfft.irfft2(sfft.rfft2(field) * tf, s=(rows, cols)), dtype=np.float32)


def _filtered_noise(
    rng: np.random.Generator, rows: int, cols: int, sigma_rc: tuple[float, float], *, real: bool
) -> npt.NDArray[np.complex64] | F32:
    """White Gaussian noise filtered by a Gaussian of sigma (rows, cols) [px], periodic: complex (a speckle
    field) or real. White noise is white in the frequency domain too, so it is drawn there, and only where the
    filter passes anything (|f| < 4.5 filter widths): a small part of the plane for smooth fields."""
    import scipy.fft as sfft

    fr = np.fft.fftfreq(rows)
    fc = np.fft.rfftfreq(cols) if real else np.fft.fftfreq(cols)
    keep_r = np.flatnonzero(np.abs(fr) * (2.0 * np.pi * max(sigma_rc[0], 1e-3)) < 4.5)
    keep_c = np.flatnonzero(np.abs(fc) * (2.0 * np.pi * max(sigma_rc[1], 1e-3)) < 4.5)
    tr = np.exp(-2.0 * (np.pi * sigma_rc[0] * fr[keep_r]) ** 2)
    tc = np.exp(-2.0 * (np.pi * sigma_rc[1] * fc[keep_c]) ** 2)
    block = rng.standard_normal((keep_r.size, 2 * keep_c.size), dtype=np.float32).view(np.complex64)
    block *= (tr[:, None] * tc[None, :]).astype(np.float32)
    spec = np.zeros((rows, fc.size), np.complex64)
    spec[np.ix_(keep_r, keep_c)] = block
    if real:
        return np.asarray(sfft.irfft2(spec, s=(rows, cols), overwrite_x=True), dtype=np.float32)
    return np.asarray(sfft.ifft2(spec, overwrite_x=True), dtype=np.complex64)


def _smooth_noise(rng: np.random.Generator, rows: int, cols: int, sigma_rc: tuple[float, float]) -> F32:
    """A Gaussian random field of unit std, smoothed with sigma (rows, cols) [px] (periodic)."""
    f = np.asarray(_filtered_noise(rng, rows, cols, sigma_rc, real=True), np.float32)
    f /= float(f.std()) + 1e-12
    return f


class _AlongSpine:
    """A bank of random 2-D fields laid along the spine: segment j (pitch `pitch_mm`) shows rows
    oy[j] : oy[j] + rows of bank slot `slot[j]` (a contiguous view); a frame at s blends segments j and j + 1
    with variance-preserving weights."""

    def __init__(self, rng: np.random.Generator, bank: F32, rows: int, pitch_mm: float) -> None:
        self.bank = bank
        self.rows = rows
        self.pitch_mm = pitch_mm
        n_slots = bank.shape[0]
        # neighbouring segments use different slots, or the blend would not decorrelate
        steps = rng.integers(1, max(2, n_slots), _N_SEGMENTS)
        self.slot = np.cumsum(steps) % n_slots
        self.oy = rng.integers(0, bank.shape[1] - rows + 1, _N_SEGMENTS)

    def view(self, j: int) -> F32:
        j %= _N_SEGMENTS
        r = int(self.oy[j])
        return self.bank[int(self.slot[j]), r : r + self.rows]

    def at(self, s_mm: float) -> tuple[F32, F32, float, float]:
        """The two fields at `s_mm` and their weights (cos, sin; their squares sum to 1)."""
        u = s_mm / self.pitch_mm
        j = math.floor(u)
        f = u - j
        return self.view(j), self.view(j + 1), math.cos(0.5 * math.pi * f), math.sin(0.5 * math.pi * f)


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
        speckle = self._speckle_bank(max(2, cfg.speckle_bank_size), h + pad, w)
        self._speckle = _AlongSpine(rng, speckle, h, cfg.speckle_decorrelation_mm)
        self._tissue = _AlongSpine(rng, self._tissue_bank(6, h + pad, wc), h, 4.0)
        self._clutter = _AlongSpine(rng, self._clutter_bank(6, h + pad, wc), h, 3.0)
        # bone-echo texture along (s, x): rows every 0.5 mm along the spine, smooth over ~1.5 mm laterally
        self._tex_pitch_mm = 0.5
        tex_sigma = (1.5 / self._tex_pitch_mm, 1.2 / self._dx)
        self._bone_tex = (cfg.bone_texture_db * self._k) * _smooth_noise(rng, 2048, wc, tex_sigma)
        self._bone_jitter = 0.35 * _smooth_noise(rng, 2048, wc, (2.0 / self._tex_pitch_mm, 2.5 / self._dx))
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

    # ------------------------------------------------------------------ banks, built once
    def _speckle_bank(self, n: int, rows: int, cols: int) -> F32:
        """Log-speckle fields in gray levels with median 0: `speckle_looks` compounded Rayleigh looks,
        log-compressed, lightly smoothed (display post-processing), shaped by `speckle_gamma`, scaled by
        `speckle_scale`."""
        cfg = self.config
        psf = (cfg.speckle_axial_mm * self._px_z, cfg.speckle_lateral_mm * self._px_x)
        out = np.empty((n, rows, cols), np.float32)
        for i in range(n):
            inten = np.zeros((rows, cols), np.float32)
            for _ in range(max(1, cfg.speckle_looks)):
                field = _filtered_noise(self._rng, rows, cols, psf, real=False)
                inten += np.square(np.abs(field))
            inten *= 1.0 / float(inten.mean())
            np.maximum(inten, 1e-6, out=inten)
            logm = np.log10(inten)
            logm *= 10.0
            if cfg.speckle_post_mm > 0:
                logm = _blur(logm, (cfg.speckle_post_mm * self._px_z, cfg.speckle_post_mm * self._px_x))
            logm -= np.median(logm[::5, ::5])
            if cfg.speckle_gamma > 0:
                # a gray map slightly convex over the speckle's range: bright grains on a darker ground, as
                # scanners show (skew ≈ +0.2 rather than the −0.5 of a pure log), with the same spread
                spread = float(logm.std())
                logm *= cfg.speckle_gamma / spread
                curved = np.exp(logm)
                curved -= np.median(curved[::5, ::5])
                curved *= spread / float(curved.std())
                logm = curved
            out[i] = logm * (self._k * cfg.speckle_scale)
        return out

    def _tissue_bank(self, n: int, rows: int, cols: int) -> F32:
        """Tissue texture in gray levels: sparse, laterally elongated bright streaks (perimysium, septa) on a
        millimetre-scale echogenicity variation."""
        cfg = self.config
        streak = (0.12 * self._px_z, 2.5 / self._dx)
        blob = (1.2 * self._px_z, 1.8 / self._dx)
        out = np.empty((n, rows, cols), np.float32)
        for i in range(n):
            streaks = np.clip((_smooth_noise(self._rng, rows, cols, streak) - 1.0) / 1.5, 0.0, 1.0)
            blobs = _smooth_noise(self._rng, rows, cols, blob)
            out[i] = self._k * (cfg.striation_db * streaks + cfg.inhomogeneity_db * blobs)
        return out

    def _clutter_bank(self, n: int, rows: int, cols: int) -> F32:
        """Blotchy haze in gray levels around 0 (std 4 dB), blobs of ~1.5 mm."""
        sig = (1.2 * self._px_z, 1.8 / self._dx)
        out = np.empty((n, rows, cols), np.float32)
        for i in range(n):
            out[i] = (4.0 * self._k) * _smooth_noise(self._rng, rows, cols, sig)
        return out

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

"""The random fields of the B-mode renderers: speckle through the point-spread function, tissue texture, haze.

Speckle is the log of a Rayleigh-distributed envelope: a complex Gaussian field filtered by the point-spread
function (sizes in mm), log-compressed, lightly smoothed and shaped by a slightly convex gray map over its
range, which gives the bright grains and the symmetric histogram of real scanners' speckle. The fields are
built once, in banks, and laid along the spine (`AlongSpine`): a bank of independent fields at a pitch of
`speckle_decorrelation_mm` (about the elevational beam width); a frame at `s` blends the two fields of its
segment with weights cos(πf/2), sin(πf/2) (f: its fraction of the segment), which keeps the speckle variance
constant. Averaged over positions, the speckle of frames 0.5 mm apart correlates at ~0.88, 1 mm at ~0.6,
1.5 mm at ~0.35, 3 mm at ~0.05 (default pitch). Each segment draws its bank slot and a crop offset once, from
the seed, so the pattern does not repeat visibly along a scan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from spinefuse.sim.bmode_config import BModeConfig

from ..arrays import Float32Array

F32 = Float32Array

_N_SEGMENTS = 4096  # segments along the spine before the tissue-fixed layouts wrap around


def _gaussian_transfer(rows: int, cols: int, sigma_rc: tuple[float, float]) -> F32:
    """Frequency response (rows × cols, FFT order) of a Gaussian blur of sigma (rows, cols) [px]."""
    fr = np.fft.fftfreq(rows).astype(np.float32)
    fc = np.fft.fftfreq(cols).astype(np.float32)
    tr = np.exp(-2.0 * (np.pi * sigma_rc[0] * fr) ** 2)
    tc = np.exp(-2.0 * (np.pi * sigma_rc[1] * fc) ** 2)
    return np.asarray(tr[:, None] * tc[None, :], dtype=np.float32)


def blur(field: F32, sigma_rc: tuple[float, float]) -> F32:
    """Periodic Gaussian blur of a real 2-D field with sigma (rows, cols) [px]."""
    import scipy.fft as sfft  # imported on first use: `spinefuse --help` lists the families of this package

    rows, cols = field.shape
    tf = _gaussian_transfer(rows, cols, sigma_rc)[:, : cols // 2 + 1]
    return np.asarray(sfft.irfft2(sfft.rfft2(field) * tf, s=(rows, cols)), dtype=np.float32)


def filtered_noise(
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


def smooth_noise(rng: np.random.Generator, rows: int, cols: int, sigma_rc: tuple[float, float]) -> F32:
    """A Gaussian random field of unit std, smoothed with sigma (rows, cols) [px] (periodic)."""
    f = np.asarray(filtered_noise(rng, rows, cols, sigma_rc, real=True), np.float32)
    f /= float(f.std()) + 1e-12
    return f


class AlongSpine:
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


@dataclass(frozen=True)
class Sampling:
    """How a view samples its fields: rows per mm of depth, full-resolution columns per mm, the column pitch
    of the structure image [mm], and display gray levels per dB."""

    rows_per_mm: float
    cols_per_mm: float
    col_pitch_mm: float
    gray_per_db: float


def speckle_bank(
    rng: np.random.Generator, config: BModeConfig, n: int, rows: int, cols: int, sampling: Sampling
) -> F32:
    """Log-speckle fields in gray levels with median 0: `speckle_looks` compounded Rayleigh looks,
    log-compressed, lightly smoothed (display post-processing), shaped by `speckle_gamma`, scaled by
    `speckle_scale`."""
    cfg = config
    rows_per_mm, cols_per_mm = sampling.rows_per_mm, sampling.cols_per_mm
    psf = (cfg.speckle_axial_mm * rows_per_mm, cfg.speckle_lateral_mm * cols_per_mm)
    out = np.empty((n, rows, cols), np.float32)
    for i in range(n):
        inten = np.zeros((rows, cols), np.float32)
        for _ in range(max(1, cfg.speckle_looks)):
            field = filtered_noise(rng, rows, cols, psf, real=False)
            inten += np.square(np.abs(field))
        inten *= 1.0 / float(inten.mean())
        np.maximum(inten, 1e-6, out=inten)
        logm = np.log10(inten)
        logm *= 10.0
        if cfg.speckle_post_mm > 0:
            logm = blur(logm, (cfg.speckle_post_mm * rows_per_mm, cfg.speckle_post_mm * cols_per_mm))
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
        out[i] = logm * (sampling.gray_per_db * cfg.speckle_scale)
    return out


def tissue_bank(
    rng: np.random.Generator, config: BModeConfig, n: int, rows: int, cols: int, sampling: Sampling
) -> F32:
    """Tissue texture in gray levels: sparse, laterally elongated bright streaks (perimysium, septa) on a
    millimetre-scale echogenicity variation."""
    streak = (0.12 * sampling.rows_per_mm, 2.5 / sampling.col_pitch_mm)
    blob = (1.2 * sampling.rows_per_mm, 1.8 / sampling.col_pitch_mm)
    out = np.empty((n, rows, cols), np.float32)
    for i in range(n):
        streaks = np.clip((smooth_noise(rng, rows, cols, streak) - 1.0) / 1.5, 0.0, 1.0)
        blobs = smooth_noise(rng, rows, cols, blob)
        out[i] = sampling.gray_per_db * (config.striation_db * streaks + config.inhomogeneity_db * blobs)
    return out


def clutter_bank(rng: np.random.Generator, n: int, rows: int, cols: int, sampling: Sampling) -> F32:
    """Blotchy haze in gray levels around 0 (std 4 dB), blobs of ~1.5 mm."""
    sig = (1.2 * sampling.rows_per_mm, 1.8 / sampling.col_pitch_mm)
    out = np.empty((n, rows, cols), np.float32)
    for i in range(n):
        out[i] = (4.0 * sampling.gray_per_db) * smooth_noise(rng, rows, cols, sig)
    return out

"""Frame preparation: find the image region of recorded B-mode frames, crop to it, mask what is drawn on it.

A recorded frame is usually a screen capture, not the beamformer's image (`sim.display`): the B-mode image
sits in part of the frame beside letterbox bars and a side panel of controls, and the scanner draws text,
a depth scale, a focus marker or a colour bar over and beside it. `find_frame_region` decides, once per
session from an evenly spaced sample of frames, where the image is:

* **Image pixels** carry speckle: their local gray-level variation (mean absolute difference to the
  neighbouring pixels over a 5 × 5 px window) exceeds `texture_gray` in at least `active_fraction` of the
  sampled frames. A bottom of the image that is black in every sampled frame cannot be told from a bar and
  is cropped with it. Letterbox bars are flat (no texture in any frame); text, ticks and glyphs only have
  texture along their strokes, a small fraction of a column. Colour (chromatic) pixels of an RGB frame
  (colour bars, coloured markers) never count as image.
* **The box**: the longest run of columns in which at least `line_fraction` of the pixels are image
  pixels, then within those columns the longest run of rows with at least `row_fraction` of image pixels;
  then up to `bar_shrink_px` flat lines at the bar's gray level are trimmed off each side (texture spreads
  a few px into a bar, JPEG rings into it).
  A box that trims less than `min_trim_px` on every side is not applied (the frames pass unchanged).
* **Linear or sector**: the width of the image pixels' span per row, at the top of the box against the
  bottom; a top narrower than `sector_ratio` of the bottom is a curvilinear (convex/phased) sector, whose
  edges are fitted as two lines; pixels outside the fan are set to 0.
* **Overlay inside the box**: pixels that are bright (≥ `overlay_gray`) in at least `overlay_frames` of the
  sampled frames, vary little over them (`overlay_std_gray`), stand out from their neighbourhood as a
  stroke does (`overlay_contrast_gray`), and are few (≤ `max_overlay_fraction` of the box) — text and
  markers stay put while the tissue under a moving probe does not. They (dilated by 1 px) are replaced by
  the frame's median gray in the box. A JPEG-compressed overlay varies more and is partly missed.
* **Pixel size**: from the recording (PLUS ``ElementSpacing``: `FrameStream.pixel_spacing_mm`), else the
  row spacing from the imaging depth of the metadata (``probe.depth_mm`` over the box height); a spacing
  implying an image outside 5–300 mm is not believed (PLUS writes ``1 1 1`` when it does not know). When
  both spacings are known and differ by more than 2 %, the crop is resampled to square pixels at the finer
  one (`resample`). The frame CNN resizes its input to a fixed size anyway, so this changes its aspect only;
  the bone cue (`signals.bone_cue`) reads depths in mm from it.

The region is a plain record (`FrameRegion.to_dict`): written with the ultrasound signal into report.json
and shown by `spinefuse inspect`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from ..arrays import BoolArray, FloatArray
from ..config import Config
from ..errors import InputError
from ..io.session import FrameSource, FrameStream
from .resize import resize_bilinear

Shape = Literal["linear", "sector"]
SpacingSource = Literal["recording", "depth", "none"]
PLAUSIBLE_EXTENT_MM = (5.0, 300.0)
"""Depth and width [mm] an ultrasound image can have; a pixel spacing implying more or less is not
believed."""


@dataclass(frozen=True)
class FrameRegionConfig(Config):
    """How the image region is found (see the module docstring). Gray levels are of 0–255 frames."""

    sample_frames: int = 24
    """Frames, evenly spaced over the session, the region is decided from."""
    texture_gray: float = 1.0
    """Local variation [gray levels] (`texture`) from which a pixel carries image texture in a frame (an
    XviD-compressed capture's deep tissue varies by little more)."""
    active_fraction: float = 0.1
    """A pixel is an image pixel when textured in at least this fraction of the sampled frames (deep
    tissue under low gain is black in most frames and shows an echo now and then; a bar never does)."""
    line_fraction: float = 0.25
    """A column belongs to the image when at least this fraction of its pixels are image pixels (under a
    bone's acoustic shadow half a column can be too dark to carry texture)."""
    row_fraction: float = 0.1
    """A row (within the image's columns) belongs to the image from this fraction on (a sector's top row
    is narrow)."""
    bar_tolerance_gray: float = 8.0
    """A line within this [gray levels] of the bars' level in 75 % of its pixels is bar (`_shrink_to_image`;
    JPEG rings up to ~7 gray levels into a black bar beside the image)."""
    bar_shrink_px: int = 8
    """At most this many such lines [px] are trimmed off each side (a JPEG block)."""
    min_trim_px: int = 2
    """A box trimming less than this [px] on every side is not applied."""
    sector_ratio: float = 0.75
    """A top span narrower than this fraction of the bottom span is a sector."""
    overlay_gray: float = 200.0
    """Gray level [0–255] from which a pixel that stays put counts as drawn on the image."""
    overlay_frames: float = 0.9
    """Fraction of the sampled frames in which such a pixel is that bright."""
    overlay_std_gray: float = 6.0
    """... and the most its gray level varies over them [gray levels, standard deviation]: tissue under a
    moving probe varies by more (its speckle moves), a drawn pixel by less unless JPEG blurs it."""
    overlay_contrast_gray: float = 40.0
    """... and how much brighter than the mean of its 7 × 7 px neighbourhood [gray levels]: a stroke of text
    or a tick is, a saturated patch of tissue is not."""
    max_overlay_fraction: float = 0.1
    """More such pixels than this fraction of the box are taken for static tissue, not an overlay."""
    chroma_gray: float = 20.0
    """An RGB pixel whose channels differ by more than this [gray levels] is colour, not B-mode."""
    resample: bool = True
    """Resample to square pixels when both pixel spacings are known."""

    def __post_init__(self) -> None:
        if self.sample_frames < 1:
            raise InputError(f"sample_frames must be at least 1, got {self.sample_frames}")
        for name in ("active_fraction", "line_fraction", "row_fraction", "sector_ratio", "overlay_frames"):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise InputError(f"{name} must lie in (0, 1], got {value}")


@dataclass(frozen=True)
class FrameRegion:
    """Where the B-mode image lies in a session's frames, and how the frames are prepared from it.

    Rows and columns are of the recorded frame [px], `stop` exclusive.
    """

    frame_shape: tuple[int, int]
    """(height, width) [px] of the recorded frames."""
    rows: tuple[int, int]
    """(start, stop) rows [px] of the image region."""
    cols: tuple[int, int]
    """(start, stop) columns [px] of the image region."""
    shape: Shape = "linear"
    applied: bool = True
    """False when the box is (nearly) the whole frame: the frames pass unchanged."""
    sector_edges: tuple[tuple[float, float], tuple[float, float]] | None = None
    """A sector's left and right edges as columns x = a + b·row [px] (frame coordinates)."""
    overlay: BoolArray | None = field(default=None, repr=False, compare=False)
    """Overlay pixels inside the region (region shape), replaced by the frame's median; None: none."""
    pixel_spacing_mm: tuple[float | None, float | None] = (None, None)
    """(row, column) spacing [mm/px] of the recorded frames, None where unknown."""
    spacing_source: SpacingSource = "none"
    spacing_note: str = ""
    output_shape: tuple[int, int] | None = None
    """(height, width) [px] the crop is resampled to; None: not resampled."""
    frames_sampled: int = 0
    image_fraction: float = 1.0
    """Fraction of the region's pixels that were image pixels (texture) in the sample."""

    @property
    def height(self) -> int:
        return self.rows[1] - self.rows[0]

    @property
    def width(self) -> int:
        return self.cols[1] - self.cols[0]

    @property
    def size_mm(self) -> tuple[float | None, float | None]:
        """(depth, width) [mm] of the region where the spacings are known."""
        dr, dc = self.pixel_spacing_mm
        return (None if dr is None else dr * self.height, None if dc is None else dc * self.width)

    @property
    def prepared_spacing_mm(self) -> tuple[float | None, float | None]:
        """(row, column) spacing [mm/px] of the prepared frames."""
        dr, dc = self.pixel_spacing_mm
        if self.output_shape is None:
            return dr, dc
        depth, width = self.size_mm
        h, w = self.output_shape
        return (None if depth is None else depth / h, None if width is None else width / w)

    @property
    def overlay_pixels(self) -> int:
        return 0 if self.overlay is None else int(self.overlay.sum())

    def prepare(self, image: npt.NDArray[Any]) -> npt.NDArray[Any]:
        """One recorded frame (H×W or H×W×C) as the models see it: cropped, overlay and out-of-fan pixels
        filled, resampled to square pixels when `output_shape` says so. Same dtype as given."""
        img = np.asarray(image)
        if img.shape[:2] != self.frame_shape:
            raise InputError(
                f"frame of {img.shape[0]}×{img.shape[1]} px given to a region found on "
                f"{self.frame_shape[0]}×{self.frame_shape[1]} px frames"
            )
        if not self.applied and self.overlay is None and self.output_shape is None:
            return img
        out = img[self.rows[0] : self.rows[1], self.cols[0] : self.cols[1]].copy()
        if self.overlay is not None:
            fill = np.median(out[~self.overlay], axis=0) if np.any(~self.overlay) else 0
            out[self.overlay] = np.asarray(fill).astype(out.dtype)
        if self.shape == "sector" and self.sector_edges is not None:
            out[~self._fan()] = 0
        if self.output_shape is not None and self.output_shape != out.shape[:2]:
            out = _resize_like(out, self.output_shape)
        return out

    def _fan(self) -> BoolArray:
        assert self.sector_edges is not None
        (al, bl), (ar, br) = self.sector_edges
        r = np.arange(self.rows[0], self.rows[1], dtype=np.float64)[:, None]
        c = np.arange(self.cols[0], self.cols[1], dtype=np.float64)[None, :]
        return np.asarray((c >= al + bl * r - 1.0) & (c <= ar + br * r + 1.0))

    def prepared_stream(self, frames: FrameStream) -> FrameStream:
        """`frames`, lazily prepared (`prepare` per frame as it is read); `frames` itself when nothing is
        to be done."""
        if not self.applied and self.overlay is None and self.output_shape is None:
            return frames
        shape = self.output_shape or (self.height, self.width)
        return FrameStream(
            _PreparedSource(frames, self),
            topic=frames.topic,
            encoding=frames.encoding,
            shape=shape,
            pixel_spacing_mm=_both(self.prepared_spacing_mm),
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready record (report.json, `inspect --json`)."""
        depth, width = self.size_mm
        return {
            "frame_shape": list(self.frame_shape),
            "rows": list(self.rows),
            "cols": list(self.cols),
            "height_px": self.height,
            "width_px": self.width,
            "shape": self.shape,
            "applied": self.applied,
            "sector_edges": [list(e) for e in self.sector_edges] if self.sector_edges else None,
            "overlay_pixels": self.overlay_pixels,
            "pixel_spacing_mm": list(self.pixel_spacing_mm),
            "spacing_source": self.spacing_source,
            "spacing_note": self.spacing_note,
            "depth_mm": depth,
            "width_mm": width,
            "output_shape": list(self.output_shape) if self.output_shape else None,
            "frames_sampled": self.frames_sampled,
            "image_fraction": self.image_fraction,
        }

    def summary(self) -> str:
        """One line for people: 'rows 0–640, columns 118–640 (640 × 522 px of 640 × 640), linear; ...'."""
        h, w = self.frame_shape
        text = (
            f"rows {self.rows[0]}–{self.rows[1]}, columns {self.cols[0]}–{self.cols[1]} "
            f"({self.height} × {self.width} px of {h} × {w}), {self.shape}"
        )
        if not self.applied:
            text += ", the whole frame (nothing cropped)"
        if self.overlay_pixels:
            text += f", {self.overlay_pixels} overlay px masked"
        depth, width = self.size_mm
        if depth is not None:
            text += f"; {depth:.1f} mm deep" + (f" × {width:.1f} mm wide" if width is not None else "")
            text += f" ({self.spacing_source})"
        elif self.spacing_note:
            text += f"; pixel size unknown ({self.spacing_note})"
        return text


def _both(spacing: tuple[float | None, float | None]) -> tuple[float, float] | None:
    return None if spacing[0] is None or spacing[1] is None else (spacing[0], spacing[1])


def _resize_like(image: npt.NDArray[Any], size: tuple[int, int]) -> npt.NDArray[Any]:
    """`image` (H×W or H×W×C, any dtype) resized bilinearly to `size` (height, width), same dtype."""
    x = np.asarray(image, dtype=np.float32)
    channels = x[None] if x.ndim == 2 else np.moveaxis(x, -1, 0)
    out = resize_bilinear(np.ascontiguousarray(channels), size, antialias=True)
    out = out[0] if x.ndim == 2 else np.moveaxis(out, 0, -1)
    if np.issubdtype(image.dtype, np.integer):
        info = np.iinfo(image.dtype)
        out = np.clip(np.rint(out), info.min, info.max)
    return out.astype(image.dtype)


class _PreparedSource(FrameSource):
    """The frames of a stream, prepared by a region as they are read."""

    def __init__(self, frames: FrameStream, region: FrameRegion) -> None:
        super().__init__(frames.t_ns)
        self._frames = frames
        self._region = region

    def read(self, index: int) -> npt.NDArray[Any]:
        return self._region.prepare(self._frames[index].image)

    def iter_range(self, start: int, stop: int) -> Iterator[npt.NDArray[Any]]:
        for frame in self._frames[start:stop]:
            yield self._region.prepare(frame.image)

    def iter_indices(self, indices: Sequence[int]) -> Iterator[npt.NDArray[Any]]:
        for frame in self._frames.iter_indices(indices):
            yield self._region.prepare(frame.image)


def _gray255(image: npt.NDArray[Any], chroma_gray: float) -> tuple[npt.NDArray[Any], BoolArray | None]:
    """A frame as gray levels 0–255 (float; a uint8 grayscale frame as it is, whose integer levels the
    texture and the median take exactly and faster) and, for RGB, its chromatic pixels (channels differing
    by more than `chroma_gray`)."""
    img = np.asarray(image)
    if img.ndim == 2 and img.dtype == np.uint8:
        return img, None
    scale = 255.0 / 65535.0 if img.dtype == np.uint16 else 255.0 if img.dtype.kind == "f" else 1.0
    if img.ndim == 3:
        rgb = img[..., :3].astype(np.float64) * scale
        chroma = (rgb.max(axis=-1) - rgb.min(axis=-1)) > chroma_gray
        return rgb @ np.array([0.299, 0.587, 0.114]), chroma
    return img.astype(np.float64) * scale, None


def _box_mean(x: FloatArray, k: int = 5) -> FloatArray:
    """Mean over the odd k × k window centred on each pixel, the image's edge pixels repeated beyond it
    (summed-area table: a handful of numpy passes, no scipy import at start-up)."""
    half = k // 2
    padded = np.pad(np.asarray(x, dtype=np.float64), half, mode="edge")
    table = np.zeros((padded.shape[0] + 1, padded.shape[1] + 1))
    table[1:, 1:] = padded.cumsum(axis=0).cumsum(axis=1)
    window = table[k:, k:] - table[:-k, k:] - table[k:, :-k] + table[:-k, :-k]
    return np.asarray(window / float(k * k), dtype=np.float64)


def _dilate(mask: BoolArray) -> BoolArray:
    """`mask` grown by one pixel to its 4 neighbours (nothing beyond the image's edge)."""
    out = mask.copy()
    out[1:, :] |= mask[:-1, :]
    out[:-1, :] |= mask[1:, :]
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out


def _box_sum_int16(x: npt.NDArray[np.int16], k: int = 5) -> npt.NDArray[np.int16]:
    """Sum over the odd k × k window centred on each pixel, edge pixels repeated beyond the image, by shifted
    adds (the caller keeps k² · max(x) within int16)."""
    padded = np.pad(x, k // 2, mode="edge")
    rows, cols = x.shape
    across = padded[:, :cols].copy()
    for j in range(1, k):
        across += padded[:, j : cols + j]
    out = across[:rows].copy()
    for i in range(1, k):
        out += across[i : rows + i]
    return out


def texture(gray: npt.NDArray[Any]) -> FloatArray:
    """Local variation [gray levels] of one frame: the mean absolute difference of each pixel to its right
    and lower neighbours, averaged over 5 × 5 px. A uint8 frame is summed in integers (the same values,
    each the exact window sum divided once)."""
    if gray.dtype == np.uint8:
        g = gray.astype(np.int16)
        d16 = np.zeros(g.shape, dtype=np.int16)
        d16[:, :-1] += np.abs(np.diff(g, axis=1))
        d16[:-1, :] += np.abs(np.diff(g, axis=0))
        return np.asarray(_box_sum_int16(d16, 5) / 50.0, dtype=np.float64)  # ≤ 25 · 510 fits int16
    d = np.zeros_like(gray, dtype=np.float64)
    d[:, :-1] += np.abs(np.diff(gray, axis=1))
    d[:-1, :] += np.abs(np.diff(gray, axis=0))
    return _box_mean(d / 2.0, 5)


def _quantile_reaches(stack: FloatArray, q: float, threshold: float) -> BoolArray:
    """`np.quantile(stack, q, axis=0) >= threshold` (linear interpolation), from counts: only the pixels
    whose quantile falls between a value below the threshold and one at or above it are interpolated."""
    k = stack.shape[0]
    position = (k - 1) * q
    low = int(np.floor(position))
    above = (stack >= threshold).sum(axis=0)  # the top `above` of the sorted values reach it
    first_reaching = k - above
    out = low >= first_reaching
    if position > low:
        between = low + 1 == first_reaching
        if np.any(between):
            out[between] = np.quantile(stack[:, between], q, axis=0) >= threshold
    return np.asarray(out, dtype=bool)


def _shrink_to_image(
    median: FloatArray, rows: tuple[int, int], cols: tuple[int, int], bar: float, tol: float, most: int
) -> tuple[tuple[int, int], tuple[int, int]]:
    """`rows`, `cols` with up to `most` flat lines trimmed off each side: a line whose temporal-median gray
    levels lie within `tol` of the bar's level `bar` in 75 % of its pixels is bar, not image (texture
    near a bar's edge spreads a few px into it)."""
    r0, r1 = rows
    c0, c1 = cols

    def flat(line: FloatArray) -> bool:
        return bool(line.size) and float(np.mean(np.abs(line - bar) <= tol)) >= 0.75

    for _ in range(most):
        if r1 - r0 > 8 and flat(median[r0, c0:c1]):
            r0 += 1
        if r1 - r0 > 8 and flat(median[r1 - 1, c0:c1]):
            r1 -= 1
        if c1 - c0 > 8 and flat(median[r0:r1, c0]):
            c0 += 1
        if c1 - c0 > 8 and flat(median[r0:r1, c1 - 1]):
            c1 -= 1
    return (r0, r1), (c0, c1)


def _longest_run(mask: BoolArray) -> tuple[int, int] | None:
    """(start, stop) of the longest run of True, None when there is none."""
    if not np.any(mask):
        return None
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(m))
    starts, stops = edges[::2], edges[1::2]
    k = int(np.argmax(stops - starts))
    return int(starts[k]), int(stops[k])


def _sample_indices(n: int, k: int) -> list[int]:
    if n <= k:
        return list(range(n))
    return sorted({round(v) for v in np.linspace(0, n - 1, k)})


def _fit_edges(
    active: BoolArray, rows: tuple[int, int], cols: tuple[int, int]
) -> tuple[tuple[tuple[float, float], tuple[float, float]], float]:
    """Left and right edges of the image pixels per row, fitted as lines x = a + b·row over the upper 60 %
    of the rows, and the ratio of the span at the top tenth of the rows to that at the bottom third."""
    sub = active[rows[0] : rows[1], cols[0] : cols[1]]
    r_idx, left, right = [], [], []
    for i, line in enumerate(sub):
        on = np.flatnonzero(line)
        if len(on) >= 2:
            r_idx.append(rows[0] + i)
            left.append(cols[0] + on[0])
            right.append(cols[0] + on[-1])
    if len(r_idx) < 4:
        return ((float(cols[0]), 0.0), (float(cols[1] - 1), 0.0)), 1.0
    r = np.asarray(r_idx, dtype=np.float64)
    span = np.asarray(right, dtype=np.float64) - np.asarray(left, dtype=np.float64)
    n = len(r)
    top = float(np.median(span[: max(1, n // 10)]))
    bottom = float(np.median(span[-max(1, n // 3) :]))
    upper = slice(0, max(4, round(0.6 * n)))  # a sector's bottom is an arc: fit the straight edges above it
    bl, al = np.polyfit(r[upper], np.asarray(left, dtype=np.float64)[upper], 1)
    br, ar = np.polyfit(r[upper], np.asarray(right, dtype=np.float64)[upper], 1)
    return ((float(al), float(bl)), (float(ar), float(br))), top / bottom if bottom > 0 else 1.0


def resolve_spacing(
    height_px: int,
    width_px: int,
    recorded_mm: tuple[float, float] | None = None,
    depth_mm: float | None = None,
) -> tuple[tuple[float | None, float | None], SpacingSource, str]:
    """(row, column) pixel spacing [mm/px] of an image region `height_px` × `width_px`, where it came from,
    and a note: the recording's own spacing when plausible, else the row spacing from the imaging depth
    [mm], else unknown (see the module docstring)."""
    lo, hi = PLAUSIBLE_EXTENT_MM
    notes = []
    if recorded_mm is not None:
        dr, dc = float(recorded_mm[0]), float(recorded_mm[1])
        depth, width = dr * height_px, dc * width_px
        if dr > 0 and dc > 0 and lo <= depth <= hi and lo <= width <= hi:
            return (dr, dc), "recording", f"{dr:g} × {dc:g} mm/px recorded with the frames"
        notes.append(
            f"the recorded spacing {dr:g} × {dc:g} mm/px would make the image {depth:.0f} × {width:.0f} mm "
            f"(outside {lo:g}–{hi:g} mm), so it is not used"
        )
    if depth_mm is not None and lo <= float(depth_mm) <= hi and height_px > 0:
        dr = float(depth_mm) / height_px
        notes.append(f"rows from the imaging depth {float(depth_mm):g} mm; column spacing unknown")
        return (dr, None), "depth", "; ".join(notes)
    notes.append("no pixel spacing or imaging depth recorded")
    return (None, None), "none", "; ".join(notes)


def find_frame_region(
    frames: FrameStream | Sequence[npt.NDArray[Any]],
    config: FrameRegionConfig | None = None,
    *,
    pixel_spacing_mm: tuple[float, float] | None = None,
    depth_mm: float | None = None,
) -> FrameRegion:
    """The image region of `frames` (a `FrameStream`, or a sequence of H×W / H×W×C images of one shape),
    decided from `config.sample_frames` frames evenly spaced over them (see the module docstring).

    `pixel_spacing_mm`: (row, column) spacing [mm/px] the recording gives (default: the stream's own);
    `depth_mm`: the imaging depth [mm] from the session's metadata."""
    config = config or FrameRegionConfig()
    n = len(frames)
    if n == 0:
        raise InputError("no frames to find the image region of")
    idx = _sample_indices(n, config.sample_frames)
    if isinstance(frames, FrameStream):
        images = [f.image for f in frames.iter_indices(idx)]
        if pixel_spacing_mm is None:
            pixel_spacing_mm = frames.pixel_spacing_mm
    else:
        images = [np.asarray(frames[i]) for i in idx]
    shape = images[0].shape[:2]
    if any(img.shape[:2] != shape for img in images):
        raise InputError("the sampled frames differ in size; a region needs frames of one size")
    h, w = int(shape[0]), int(shape[1])
    textures, grays = [], []
    for img in images:
        gray, chroma = _gray255(img, config.chroma_gray)
        tex = texture(gray)
        if chroma is not None:
            tex[_box_mean(chroma.astype(np.float64), 5) > 0] = 0.0
        textures.append(tex)
        grays.append(gray)
    k = len(images)
    stack = np.stack(grays)
    active = _quantile_reaches(np.stack(textures), 1.0 - config.active_fraction, config.texture_gray)
    del textures
    median = np.median(stack, axis=0)
    col_run = _longest_run(active.mean(axis=0) >= config.line_fraction)
    if col_run is None:
        col_run = (0, w)  # no texture anywhere (blank frames): keep the whole frame
        row_run: tuple[int, int] | None = (0, h)
    else:
        row_run = _longest_run(active[:, col_run[0] : col_run[1]].mean(axis=1) >= config.row_fraction)
    rows, cols = row_run or (0, h), col_run
    outside = np.ones((h, w), dtype=bool)
    outside[rows[0] : rows[1], cols[0] : cols[1]] = False
    if np.any(outside):
        bar = float(np.median(median[outside]))
        rows, cols = _shrink_to_image(
            median, rows, cols, bar, config.bar_tolerance_gray, config.bar_shrink_px
        )
    trim = (rows[0], h - rows[1], cols[0], w - cols[1])
    applied = max(trim) >= config.min_trim_px
    if not applied:
        rows, cols = (0, h), (0, w)
    edges, ratio = _fit_edges(active, rows, cols)
    shape_kind: Shape = "sector" if ratio < config.sector_ratio else "linear"
    sector_edges = edges if shape_kind == "sector" else None
    if shape_kind == "sector":
        applied = True
    box = stack[:, rows[0] : rows[1], cols[0] : cols[1]]
    still = median[rows[0] : rows[1], cols[0] : cols[1]]
    steady = (
        ((box >= config.overlay_gray).mean(axis=0) >= config.overlay_frames)
        & (box.std(axis=0) <= config.overlay_std_gray)
        & (still - _box_mean(still, 7) >= config.overlay_contrast_gray)
    )
    overlay: BoolArray | None = None
    if 0 < steady.sum() <= config.max_overlay_fraction * steady.size:
        overlay = _dilate(steady)
    height, width = rows[1] - rows[0], cols[1] - cols[0]
    spacing, source, note = resolve_spacing(height, width, pixel_spacing_mm, depth_mm)
    output: tuple[int, int] | None = None
    both = _both(spacing)
    if config.resample and both is not None:
        dr, dc = both
        if abs(dr - dc) > 0.02 * min(dr, dc):
            fine = min(dr, dc)
            output = (max(1, round(height * dr / fine)), max(1, round(width * dc / fine)))
    return FrameRegion(
        frame_shape=(h, w),
        rows=rows,
        cols=cols,
        shape=shape_kind,
        applied=applied,
        sector_edges=sector_edges,
        overlay=overlay,
        pixel_spacing_mm=spacing,
        spacing_source=source,
        spacing_note=note,
        output_shape=output,
        frames_sampled=k,
        image_fraction=float(active[rows[0] : rows[1], cols[0] : cols[1]].mean()),
    )


def session_frame_region(session: Any, config: FrameRegionConfig | None = None) -> FrameRegion | None:
    """The image region of a `Session`'s frames (None without frames), with the imaging depth of its
    metadata (``probe.depth_mm``) and the spacing its reader found."""
    frames = session.frames
    if frames is None or len(frames) == 0:
        return None
    probe = session.metadata.get("probe") if isinstance(session.metadata, dict) else None
    depth = probe.get("depth_mm") if isinstance(probe, dict) else None
    return find_frame_region(frames, config, depth_mm=float(depth) if depth is not None else None)

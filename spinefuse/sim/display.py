"""The frame grabber between the scanner and the recording: what the recorded frame shows of the B-mode image.

Real sessions are recorded from a scanner's video output, not from its beamformer, so a recorded frame is a
screen capture: the B-mode image sits in part of the frame (letterbox borders, a side panel of controls), the
scanner draws annotations over it and beside it (probe and preset names, depth and gain readouts, a depth
scale with ticks, a focus marker), the image is resampled to the grabber's resolution (the scanner's image
is often smaller than the video frame: blur and non-square pixels), and the frames are stored compressed
(MJPEG or JPEG at quality 50–95 in common grabbers and ROS `image_transport`'s `compressed`, default
quality 80 in `cv_bridge`/`image_transport` and 75 in libjpeg). The real transverse frames in
`shared/external/spine-us/output_original.avi` show exactly this: a 640 × 640 capture with a black side
panel of ~120 px holding white control glyphs beside the image.

`FrameGrabber` applies a `DisplayConfig` to every rendered frame, one frame at a time (frames stay
streamed). The overlay is fixed per session (its layout drawn from the seed) except a readout that changes
every second, as a scanner's clock does.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from spinefuse.config import Config
from spinefuse.errors import InputError

U8 = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class DisplayConfig(Config):
    """How the grabber frames the scanner image. Fractions are of the frame's width and height."""

    image_box: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 1.0)
    """(left, top, right, bottom) of the B-mode image in the frame [fractions]; the rest is letterbox."""
    resolution_scale: float = 1.0
    """The scanner's image has this fraction of the box's pixels along each axis; it is resized up
    (bilinear) into the box [factor ≤ 1]."""
    letterbox_gray: int = 0
    """Gray level of the borders [0–255]."""
    overlay: bool = False
    """Draw the scanner's annotations (text, a depth scale, a focus marker) in and beside the image."""
    overlay_gray: int = 230
    jpeg_quality: int | None = None
    """Store every frame as JPEG at this quality [1–95] and decode it again (None: raw)."""

    def __post_init__(self) -> None:
        left, top, right, bottom = self.image_box
        if not (0.0 <= left < right <= 1.0 and 0.0 <= top < bottom <= 1.0):
            raise InputError(
                f"image_box {self.image_box} must satisfy 0 ≤ left < right ≤ 1, 0 ≤ top < bottom ≤ 1"
            )
        if not 0.05 <= self.resolution_scale <= 1.0:
            raise InputError(f"resolution_scale {self.resolution_scale} must lie in [0.05, 1]")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 95:
            raise InputError(f"jpeg_quality {self.jpeg_quality} must lie in 1..95")

    @property
    def is_identity(self) -> bool:
        """True when the grabber passes the scanner image through unchanged."""
        return (
            self.image_box == (0.0, 0.0, 1.0, 1.0)
            and self.resolution_scale == 1.0
            and not self.overlay
            and self.jpeg_quality is None
        )


_READOUTS = ("L12-5", "7.5MHz", "MSK", "Spine", "Gen", "Res", "G 52", "DR 60", "FR 30", "MI 0.9", "TIS 0.2")


class FrameGrabber:
    """Turns rendered scanner images into recorded frames of `frame_size` (width, height) [px]."""

    def __init__(self, config: DisplayConfig, frame_size: tuple[int, int], seed: int = 0) -> None:
        self.config = config
        self.width, self.height = int(frame_size[0]), int(frame_size[1])
        left, top, right, bottom = config.image_box
        self._c0, self._c1 = (
            round(left * self.width),
            max(round(left * self.width) + 8, round(right * self.width)),
        )
        self._r0, self._r1 = (
            round(top * self.height),
            max(round(top * self.height) + 8, round(bottom * self.height)),
        )
        self._c1, self._r1 = min(self._c1, self.width), min(self._r1, self.height)
        box_w, box_h = self._c1 - self._c0, self._r1 - self._r0
        self.render_size = (
            max(8, round(box_w * config.resolution_scale)),
            max(8, round(box_h * config.resolution_scale)),
        )
        self._box = (box_w, box_h)
        rng = np.random.default_rng(seed)
        self._overlay: U8 | None = None
        self._clock_at = (0, 0)
        if config.overlay:
            self._overlay, self._clock_at = self._draw_overlay(rng)
        self._frame = 0

    def _draw_overlay(self, rng: np.random.Generator) -> tuple[U8, tuple[int, int]]:
        """The static annotations as a mask (255 where drawn): readouts in the side panel (or the image's top
        corner without one), a depth scale with 1 cm ticks at the image's right edge, a focus marker."""
        from PIL import Image, ImageDraw

        mask = Image.new("L", (self.width, self.height), 0)
        draw = ImageDraw.Draw(mask)
        panel = self._c0 >= 24
        x = 2 if panel else self._c0 + 4
        y = 4 if panel else self._r0 + 4
        step = max(9, self.height // 40)
        picks = rng.choice(len(_READOUTS), size=min(len(_READOUTS), int(rng.integers(3, 8))), replace=False)
        for i in picks:
            draw.text((x, y), _READOUTS[int(i)], fill=255)
            y += step
        clock = (x, y)
        # depth scale: a tick every 1/4 of the image height, longer at the half
        xr = self._c1 - 3
        for k in range(1, 4):
            yy = self._r0 + k * (self._r1 - self._r0) // 4
            draw.line([(xr - (5 if k == 2 else 3), yy), (xr, yy)], fill=255)
        # focus marker: a small triangle at a random depth
        yf = self._r0 + int(rng.uniform(0.3, 0.7) * (self._r1 - self._r0))
        draw.polygon([(xr - 6, yf - 3), (xr - 6, yf + 3), (xr - 2, yf)], fill=255)
        return np.asarray(mask, dtype=np.uint8), clock

    def grab(self, image: U8) -> U8:
        """One recorded frame (height × width, uint8) from a rendered image of `render_size`."""
        from PIL import Image, ImageDraw

        cfg = self.config
        if cfg.is_identity and image.shape == (self.height, self.width):
            return image
        frame = np.full((self.height, self.width), cfg.letterbox_gray, np.uint8)
        if image.shape[::-1] != self._box:
            image = np.asarray(Image.fromarray(image).resize(self._box, Image.Resampling.BILINEAR), np.uint8)
        frame[self._r0 : self._r1, self._c0 : self._c1] = image
        if self._overlay is not None:
            frame[self._overlay > 0] = cfg.overlay_gray
            # a readout that changes every second (30 frames), as a scanner's clock does
            pil = Image.fromarray(frame)
            ImageDraw.Draw(pil).text(self._clock_at, f"{self._frame // 30:04d}", fill=cfg.overlay_gray)
            frame = np.asarray(pil, np.uint8)
        self._frame += 1
        if cfg.jpeg_quality is not None:
            buf = io.BytesIO()
            Image.fromarray(frame).save(buf, format="JPEG", quality=int(cfg.jpeg_quality))
            buf.seek(0)
            frame = np.asarray(Image.open(buf).convert("L"), np.uint8)
        return frame

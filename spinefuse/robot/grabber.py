"""Ultrasound frames from a frame grabber through OpenCV (`cv2.VideoCapture`), read on a background thread.

OpenCV is optional: it is imported when a grabber is opened (`pip install opencv-python-headless`). Frames
are converted to mono8 (B-mode is gray) and stamped with the given clock when read.
"""

from __future__ import annotations

import importlib
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from ..errors import ConfigError
from ..log import logger
from .backend import CapturedFrame


class FrameGrabber(Protocol):
    def poll(self) -> list[CapturedFrame]:
        """Frames grabbed since the previous call, in time order."""
        ...

    def close(self) -> None: ...


def import_cv2() -> Any:
    """OpenCV, or a ConfigError that says how to get it."""
    try:
        return importlib.import_module("cv2")
    except ImportError:
        raise ConfigError(
            "reading a frame grabber needs OpenCV, which is not installed: "
            "pip install opencv-python-headless (or use the sim backend, whose frames are simulated)"
        ) from None


class VideoCaptureGrabber:
    """A `FrameGrabber` over `cv2.VideoCapture(source)` (a device index such as 0, or a path / URL)."""

    def __init__(
        self,
        source: int | str = 0,
        *,
        width: int = 800,
        height: int = 600,
        fps: float = 30.0,
        clock: Callable[[], int] = time.time_ns,
        max_buffered: int = 600,
    ) -> None:
        cv2 = import_cv2()
        self._cv2 = cv2
        self.source = source
        self._cap = cv2.VideoCapture(source)
        if not self._cap.isOpened():
            raise ConfigError(f"OpenCV cannot open the frame grabber {source!r} (cv2.VideoCapture failed)")
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._cap.set(cv2.CAP_PROP_FPS, fps)
        self._clock = clock
        self._buffer: deque[CapturedFrame] = deque(maxlen=max_buffered)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.failed_reads = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="spinefuse-grabber", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ok, image = self._cap.read()
            stamp = int(self._clock())
            if not ok or image is None:
                self.failed_reads += 1
                time.sleep(0.005)
                continue
            if image.ndim == 3:
                image = self._cv2.cvtColor(image, self._cv2.COLOR_BGR2GRAY)
            frame = CapturedFrame(stamp, stamp, np.ascontiguousarray(image, dtype=np.uint8))
            with self._lock:
                if len(self._buffer) == self._buffer.maxlen:
                    self.dropped += 1
                self._buffer.append(frame)

    def poll(self) -> list[CapturedFrame]:
        with self._lock:
            out = list(self._buffer)
            self._buffer.clear()
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._cap.release()
        if self.failed_reads or self.dropped:
            logger.warning(
                "frame grabber %r: %d failed reads, %d frames dropped (buffer full)",
                self.source,
                self.failed_reads,
                self.dropped,
            )

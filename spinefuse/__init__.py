"""spinefuse: force-ultrasound fusion for robotic spine ultrasound."""

from __future__ import annotations

__version__ = "0.1.0"

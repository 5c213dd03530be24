"""The one error hierarchy of spinefuse.

Library code raises these; third-party exceptions are wrapped at the boundary with a message that names the
file (and topic) and says what was expected. The CLI prints ``Error: <message>`` and exits non-zero.
"""

from __future__ import annotations

from pathlib import Path


class SpinefuseError(Exception):
    """Base of every error spinefuse raises on purpose."""


class RecordingError(SpinefuseError):
    """A recording cannot be read: missing, empty, truncated beyond repair, or in an unsupported format."""

    def __init__(self, path: str | Path, message: str, *, topic: str | None = None) -> None:
        self.path = Path(path)
        self.topic = topic
        self.detail = message
        where = f"{self.path}" + (f", topic {topic!r}" if topic else "")
        super().__init__(f"{where}: {message}")


class RoleError(RecordingError):
    """No stream (or no unambiguous stream) could be found for a required role such as pose or wrench."""


class DecodeError(RecordingError):
    """A message or frame could not be decoded (unknown type, unknown image encoding, corrupt payload)."""


class SchemaError(SpinefuseError):
    """A metadata, labels, manifest or mapping document does not follow data_schema."""

    def __init__(self, source: str | Path, problems: list[str]) -> None:
        self.source = str(source)
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(problems))


class DocumentError(SpinefuseError):
    """A JSON document spinefuse reads back (a stage log, a results file, a sidecar) is missing or corrupt.

    `reason` is 'missing' or 'corrupt'; `detail` says what is wrong."""

    def __init__(self, path: str | Path, reason: str, message: str) -> None:
        self.path = Path(path)
        self.reason = reason
        self.detail = message
        super().__init__(f"{self.path}: {message}")


class ConfigError(SpinefuseError):
    """An option or configuration value is invalid."""


class InputError(SpinefuseError, ValueError):
    """A library function was given values it cannot use: arrays of the wrong shape or length, an empty
    sequence, a number out of its range, an unknown name. Also a `ValueError`, as Python has such errors."""


class SignalError(SpinefuseError):
    """A 1D signal along the spine cannot be derived: missing or unusable pose or wrench, a probe that
    does not move, no finite samples to resample."""


class SafetyStop(SpinefuseError):  # noqa: N818 - a stop, not an error in the program
    """The capture driver stopped the robot, or refused to move it: a force over the limit, a target or pose
    outside the workspace, a command stream that fell silent, no contact where one was expected.

    `reason` names the rule ('force', 'workspace', 'watchdog', 'contact', 'timeout', 'latched'); `values`
    holds the numbers behind it (e.g. ``force_n`` and ``limit_n``).
    """

    def __init__(self, reason: str, message: str, **values: float) -> None:
        self.reason = reason
        self.detail = message
        self.values = dict(values)
        super().__init__(f"safety stop ({reason}): {message}")

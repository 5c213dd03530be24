"""Reading recordings: one `open_session` over MCAP, ROS 1/ROS 2 bags, PLUS sequence files and CSV traces."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..errors import RecordingError
from .options import OpenOptions, load_mapping
from .session import (
    FacetPlane,
    Frame,
    FrameStream,
    Gap,
    Labels,
    LevelSegment,
    PoseTrack,
    RoleChoice,
    ScalarTrack,
    Session,
    StreamInfo,
    WrenchTrack,
)

__all__ = [
    "FacetPlane",
    "Frame",
    "FrameStream",
    "Gap",
    "Labels",
    "LevelSegment",
    "OpenOptions",
    "PoseTrack",
    "RoleChoice",
    "ScalarTrack",
    "Session",
    "StreamInfo",
    "WrenchTrack",
    "detect_format",
    "load_mapping",
    "open_session",
]

_MAGIC = {
    b"\x89MCAP0\r\n": "mcap",
    b"#ROSBAG V2.0": "rosbag1",
    b"SQLite format 3\x00": "rosbag2",
}
_SUFFIX = {
    ".mcap": "mcap",
    ".bag": "rosbag1",
    ".db3": "rosbag2",
    ".mha": "plus",
    ".mhd": "plus",
    ".csv": "csv",
    ".tsv": "csv",
    ".txt": "csv",
}
FORMATS = ("mcap", "rosbag1", "rosbag2", "plus", "csv")


def detect_format(path: Path) -> str:
    """The reader for `path`: by magic bytes first, then by suffix; folders are ROS 2 bags (or one MCAP)."""
    if not path.exists():
        raise RecordingError(path, "no such file or folder")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag2"
        storage = sorted(p.name for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
        if storage:
            return "rosbag2"
        raise RecordingError(path, "a folder without metadata.yaml or .db3/.mcap storage files is not a bag")
    with path.open("rb") as f:
        head = f.read(16)
    if not head:
        raise RecordingError(path, "the file is empty (0 bytes)")
    for magic, fmt in _MAGIC.items():
        if head.startswith(magic):
            return fmt
    if head.startswith(b"#ROSBAG"):
        raise RecordingError(path, f"unsupported ROS bag version {head[:12]!r} (only V2.0 is readable)")
    if head.lstrip().startswith((b"ObjectType", b"NDims")) or path.suffix.lower() in (".mha", ".mhd"):
        return "plus"
    by_suffix = _SUFFIX.get(path.suffix.lower())
    if by_suffix is None or by_suffix in ("mcap", "rosbag1", "rosbag2"):
        known = ", ".join(sorted(_SUFFIX))
        why = "its first bytes match no known format" if by_suffix else f"its suffix is not one of {known}"
        raise RecordingError(path, f"cannot tell the recording format: {why}")
    return by_suffix


def _reader(fmt: str) -> Callable[[Path, OpenOptions], Session]:
    """The reader function of a format, importing only its module (pandas, rosbags… load on demand)."""
    if fmt == "mcap":
        from .mcap import open_mcap

        return open_mcap
    if fmt == "plus":
        from .plus import open_plus

        return open_plus
    if fmt == "csv":
        from .csv import open_csv

        return open_csv
    from .rosbag import open_rosbag

    return open_rosbag


def open_session(path: str | Path, options: OpenOptions | None = None, *, fmt: str | None = None) -> Session:
    """Open any supported recording as a `Session`.

    `fmt` forces a reader ('mcap', 'rosbag1', 'rosbag2', 'plus', 'csv'); by default it is detected.
    Raises `RecordingError` (or a subclass) with the path and what is wrong.
    """
    path = Path(path)
    fmt = fmt or detect_format(path)
    if fmt not in FORMATS:
        raise RecordingError(path, f"unknown format {fmt!r} (one of {', '.join(FORMATS)})")
    try:
        return _reader(fmt)(path, options or OpenOptions())
    except OSError as exc:
        raise RecordingError(path, f"cannot read: {exc.strerror or exc}") from exc
    except MemoryError as exc:
        raise RecordingError(path, "ran out of memory reading it (a corrupt length field?)") from exc

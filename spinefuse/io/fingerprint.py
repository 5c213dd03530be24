"""Content hashes of recordings, for provenance and result caches."""

from __future__ import annotations

import hashlib
from pathlib import Path

from ..errors import RecordingError


def input_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a recording: of the file, or of a folder's files (relative names and contents, in
    sorted order) for a bag folder, leaving out the sidecars (`session.*.json` and their backups) that
    describe the recording rather than belong to it."""
    path = Path(path)
    digest = hashlib.sha256()
    if path.is_dir():
        files = sorted(
            p for p in path.rglob("*") if p.is_file() and not (p.parent == path and _is_sidecar(p.name))
        )
    elif path.is_file():
        files = [path]
    else:
        raise RecordingError(path, "no such file or folder")
    for file in files:
        if path.is_dir():
            digest.update(str(file.relative_to(path)).encode() + b"\0")
        try:
            with file.open("rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    digest.update(block)
        except OSError as exc:
            raise RecordingError(file, f"cannot be read ({exc})") from exc
    return digest.hexdigest()


def _is_sidecar(name: str) -> bool:
    return name.startswith(("session.", ".session.")) and ".json" in name

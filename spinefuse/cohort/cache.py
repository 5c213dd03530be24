"""The result cache of a cohort run: one folder per session, keyed by what the result depends on.

A session's result depends on three things, each hashed (SHA-256):

- its input: the recording's content (`io.fingerprint.input_sha256`), not its path or mtime;
- the configuration: `AnalyzeOptions.to_dict()` and the bundle's signal settings, less the torch thread
  count (`ScoringConfig.threads`), which changes how fast, not what is computed;
- the models: the bundle's fingerprint (`fusion.bundle.models_sha256`): every weight hash with the
  architecture and preprocessing around it (and, for a bundle with an int8 frame CNN, its calibration
  hash), not the bundle's path (a bundle copied to a cluster's shared disk keeps its key).

The session's key is the SHA-256 of the three (and of `CACHE_VERSION`). Its results live in
``OUT/sessions/<session>/``: the report files of `spinefuse.report.write_report`, `result.json` (what the
cohort tables need) and, written last, `key.json` (the key, its parts and the size of every file). A
result is reused when `key.json` holds the same key and every file it lists is there with its size.

A session is analysed into the hidden folder ``OUT/sessions/.<session>.partial`` and renamed into place
only when complete, so a run that is killed leaves no half result where a result belongs; the next run
removes the leftover and analyses the session again.
"""

from __future__ import annotations

import hashlib
import re
import shutil
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import __version__
from ..errors import DocumentError
from ..fsutil import json_text, read_json, sha256_json, swap_folder, write_new_file

if TYPE_CHECKING:
    from ..analyze import AnalyzeOptions
    from ..signals.settings import SignalSettings

CACHE_VERSION = 3
"""Bumped when what a cached result contains changes: every older result is then recomputed (2: scores
carry abstained levels and false positives, `evaluate.levels`; 3: fusion by the bundle's design, and its
other modality's levels when a stream is missing)."""
SESSIONS_DIR = "sessions"
KEY_FILE = "key.json"
RESULT_FILE = "result.json"
PARTIAL_SUFFIX = ".partial"
EXECUTION_ONLY_SCORING = ("threads",)
"""`ScoringConfig` fields left out of the configuration hash: they do not change the results."""

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")


def config_document(options: AnalyzeOptions, settings: SignalSettings) -> dict[str, Any]:
    """What of the configuration a result depends on: the analysis options and the signal settings."""
    doc = options.to_dict()
    doc["scoring"] = {k: v for k, v in doc["scoring"].items() if k not in EXECUTION_ONLY_SCORING}
    return {"analyze": doc, "signals": settings.to_dict()}


def config_sha256(options: AnalyzeOptions, settings: SignalSettings) -> str:
    return sha256_json(config_document(options, settings))


@dataclass(frozen=True)
class CacheKey:
    """The three hashes a session's result depends on, and the key made of them."""

    input_sha256: str
    config_sha256: str
    models_sha256: str

    @property
    def digest(self) -> str:
        return sha256_json(
            {
                "cache_version": CACHE_VERSION,
                "input": self.input_sha256,
                "config": self.config_sha256,
                "models": self.models_sha256,
            }
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "key": self.digest,
            "cache_version": CACHE_VERSION,
            "input_sha256": self.input_sha256,
            "config_sha256": self.config_sha256,
            "models_sha256": self.models_sha256,
        }


def session_dirname(session_id: str) -> str:
    """A folder name for a session id: the id itself when it is a safe name, else the id with unsafe
    characters replaced and a short hash of the id appended (so that two ids never share a folder)."""
    name = _UNSAFE.sub("_", session_id).lstrip(".")
    if name == session_id and name:
        return name
    return f"{name or 'session'}-{hashlib.sha256(session_id.encode()).hexdigest()[:8]}"


def session_dir(out_dir: Path, session_id: str) -> Path:
    return out_dir / SESSIONS_DIR / session_dirname(session_id)


def partial_dir(out_dir: Path, session_id: str) -> Path:
    return out_dir / SESSIONS_DIR / f".{session_dirname(session_id)}{PARTIAL_SUFFIX}"


def read_key(result_dir: Path) -> dict[str, Any] | None:
    """The `key.json` of a result folder, or None when it is missing or unreadable."""
    try:
        doc: dict[str, Any] = read_json(result_dir / KEY_FILE, what="result key")
    except DocumentError:
        return None
    return doc


def is_complete(result_dir: Path, key: CacheKey) -> bool:
    """Whether `result_dir` holds a whole result for `key`: `key.json` with that key, and every file it
    lists present with the size it had when written."""
    doc = read_key(result_dir)
    if doc is None or doc.get("key") != key.digest or not isinstance(doc.get("files"), dict):
        return False
    for name, size in doc["files"].items():
        path = result_dir / name
        try:
            if path.parent != result_dir or path.stat().st_size != size:
                return False
        except OSError:
            return False
    return True


def write_key(result_dir: Path, key: CacheKey, **extra: Any) -> Path:
    """Write `key.json` last into a result folder: the key, its parts, the size of every other file."""
    files = {
        p.name: p.stat().st_size for p in sorted(result_dir.iterdir()) if p.is_file() and p.name != KEY_FILE
    }
    doc = key.to_dict() | {
        "files": files,
        "spinefuse": __version__,
        "written": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    doc.update(extra)
    path = result_dir / KEY_FILE
    write_new_file(path, json_text(doc, default=str).encode())
    return path


def fresh_partial(out_dir: Path, session_id: str) -> Path:
    """An empty temporary folder for a session's result (a leftover of a killed run is removed)."""
    tmp = partial_dir(out_dir, session_id)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    return tmp


def commit(partial: Path, final: Path) -> None:
    """Move a complete result folder into place, replacing an older result of the session
    (`fsutil.swap_folder`: the old result or the new one, never a mix)."""
    swap_folder(partial, final)


def discard(partial: Path) -> None:
    shutil.rmtree(partial, ignore_errors=True)

"""Access to the contract in data_schema/: JSON Schemas of the documents spinefuse reads (recording metadata,
labels, cohort manifests, mapping files, checkpoint sidecars, model bundles, int8 model sidecars) and the
topic-role table.

Checking a document imports jsonschema (~0.1–0.5 s with its dependencies), which a short `analyze` paid to
check its model bundle's documents every time. A document found valid is remembered by a marker file named
by the SHA-256 of its canonical JSON, its kind, its schema and the spinefuse version, under
`validated_root()`; the same document is then valid at once, without jsonschema. Invalid documents are
always checked (their problems listed).
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from .errors import DocumentError

DocumentKind = Literal["metadata", "labels", "manifest", "mapping", "sidecar", "bundle", "int8"]

_SCHEMA_FILES: dict[str, str] = {
    "metadata": "session_metadata.schema.json",
    "labels": "labels.schema.json",
    "manifest": "cohort_manifest.schema.json",
    "mapping": "mapping.schema.json",
    "sidecar": "checkpoint_sidecar.schema.json",
    "bundle": "model_bundle.schema.json",
    "int8": "int8_model.schema.json",
}


def _read_json(name: str) -> Any:
    return json.loads(resources.files("spinefuse.data_schema").joinpath(name).read_text())


@cache
def load_schema(kind: DocumentKind) -> dict[str, Any]:
    """The JSON Schema for a document kind."""
    schema: dict[str, Any] = _read_json(_SCHEMA_FILES[kind])
    return schema


@cache
def topic_roles() -> dict[str, Any]:
    """data_schema/topics.json: accepted message types per role, default topic names, units."""
    table: dict[str, Any] = _read_json("topics.json")
    return table


VALIDATED_ENV = "SPINEFUSE_VALIDATED_CACHE"
"""Folder of the markers of documents found valid; empty: do not remember."""


def validated_root() -> Path | None:
    """`$SPINEFUSE_VALIDATED_CACHE`, else `$XDG_CACHE_HOME/spinefuse/validated`
    (`~/.cache/spinefuse/validated`); None when the variable is set empty."""
    given = os.environ.get(VALIDATED_ENV)
    if given is not None:
        return Path(given) if given else None
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "spinefuse" / "validated"


def _validity_marker(doc: Any, kind: DocumentKind) -> Path | None:
    """Where the marker of `doc` being valid as `kind` is, or None when it cannot be remembered (no
    folder, or `doc` is not plain JSON: a tuple or NaN would not round-trip)."""
    root = validated_root()
    if root is None:
        return None
    try:
        text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError):
        return None
    if json.loads(text) != doc:
        return None
    from . import __version__

    digest = hashlib.sha256()
    for part in (kind, __version__, json.dumps(load_schema(kind), sort_keys=True), text):
        digest.update(part.encode())
        digest.update(b"\0")
    return root / digest.hexdigest()


def validate_document(doc: Any, kind: DocumentKind) -> list[str]:
    """Every problem of `doc` against the schema of `kind`, as 'path: message' lines (empty when valid).
    A document found valid before (`validated_root`) is valid at once."""
    marker = _validity_marker(doc, kind)
    if marker is not None and marker.is_file():
        return []
    problems = _problems(doc, kind)
    if not problems and marker is not None:
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.touch()
        except OSError:  # a read-only cache only costs the check next time
            pass
    return problems


def _problems(doc: Any, kind: DocumentKind) -> list[str]:
    import jsonschema  # ~0.06 s to import: when a document is checked, not when spinefuse starts

    validator = jsonschema.Draft202012Validator(load_schema(kind))
    problems = []
    for err in sorted(validator.iter_errors(doc), key=lambda e: list(map(str, e.absolute_path))):
        where = "/".join(str(p) for p in err.absolute_path) or "(document)"
        problems.append(f"{where}: {err.message}")
    return problems


def require_valid(doc: Any, kind: DocumentKind, source: str | Path, what: str) -> None:
    """Raise `DocumentError` (reason 'corrupt') naming `source` and every problem when `doc` does not follow
    the schema of `kind`; `what` names the document in the message ('checkpoint sidecar')."""
    problems = validate_document(doc, kind)
    if problems:
        raise DocumentError(source, "corrupt", f"not a valid {what}: " + "; ".join(problems))

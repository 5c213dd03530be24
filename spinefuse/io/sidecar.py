"""Sidecar JSON files that carry session metadata and labels for formats that cannot hold them.

For a file ``scan.csv`` the sidecars are ``scan.metadata.json`` and ``scan.labels.json`` beside it; for a
bag folder ``run1/`` they are ``run1/session.metadata.json`` and ``run1/session.labels.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..errors import SchemaError
from ..schema import DocumentKind, validate_document
from .options import OpenOptions
from .session import Labels, Session


def sidecar_path(recording: Path, kind: str) -> Path:
    """Where the `kind` ('metadata' or 'labels') sidecar of `recording` lives."""
    if recording.is_dir():
        return recording / f"session.{kind}.json"
    return recording.with_name(f"{recording.name.rsplit('.', 1)[0]}.{kind}.json")


def read_document(path: Path, kind: DocumentKind) -> tuple[dict[str, Any], list[str]]:
    """Parse a JSON document and return it with its schema problems (empty when valid)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SchemaError(path, [f"cannot read {kind} as JSON: {exc}"]) from exc
    if not isinstance(doc, dict):
        raise SchemaError(path, [f"a {kind} document must be a JSON object, found {type(doc).__name__}"])
    return doc, validate_document(doc, kind)


def attach_sidecars(session: Session, options: OpenOptions) -> None:
    """Fill `session.metadata` and `session.labels` from sidecars (explicit paths win over the defaults).

    A recording's own metadata is kept unless a sidecar is named explicitly. Schema problems become
    warnings here; `spinefuse validate` reports them as errors.
    """
    for kind, explicit in (("metadata", options.metadata_path), ("labels", options.labels_path)):
        path = explicit or sidecar_path(session.source, kind)
        has_own = bool(session.metadata) if kind == "metadata" else session.labels is not None
        if not path.is_file() or (has_own and explicit is None):
            if explicit is not None:
                raise SchemaError(explicit, [f"{kind} file not found"])
            continue
        doc, problems = read_document(path, "metadata" if kind == "metadata" else "labels")
        session.warnings.extend(f"{path}: {p}" for p in problems)
        if kind == "metadata":
            session.metadata = doc
        else:
            session.labels = Labels.from_dict(doc, source=str(path))

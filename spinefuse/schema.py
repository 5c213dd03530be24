"""Access to the contract in data_schema/: JSON Schemas of the documents spinefuse reads (recording metadata,
labels, cohort manifests, mapping files, checkpoint sidecars, model bundles, int8 model sidecars) and the
topic-role table."""

from __future__ import annotations

import json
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


def validate_document(doc: Any, kind: DocumentKind) -> list[str]:
    """Every problem of `doc` against the schema of `kind`, as 'path: message' lines (empty when valid)."""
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

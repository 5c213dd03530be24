"""How a recording is to be opened: time base and role overrides (from the CLI or a mapping file)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from ..config import Config
from ..errors import SchemaError
from .session import TimeBase


@dataclass(frozen=True)
class OpenOptions(Config):
    """Options every reader understands; the ones that do not apply to a format are ignored.

    Topic overrides name the stream for a role; `fields` names, per role, the field read inside its
    messages (a path `spinefuse inspect` lists, e.g. {"pose": "reading.commanded_pose"}), in place of the
    rule that picks among several candidates (data_schema/README.md, "Decoding by structure");
    `tf_child_frame` picks the probe frame in `/tf`; `csv_columns` maps CSV roles to column names (see
    data_schema/README.md, "CSV traces"). `position_unit` / `time_unit` describe CSV columns ('m' or 'mm';
    's', 'ms', 'us' or 'ns').
    """

    time_base: TimeBase = "log"
    pose_topic: str | None = None
    wrench_topic: str | None = None
    frames_topic: str | None = None
    probability_topic: str | None = None
    tf_child_frame: str | None = None
    fields: dict[str, str] = field(default_factory=dict)
    csv_columns: dict[str, Any] = field(default_factory=dict)
    position_unit: str | None = None
    time_unit: str | None = None
    metadata_path: Path | None = None
    labels_path: Path | None = None

    def topic_for(self, role: str) -> str | None:
        value = getattr(self, f"{role}_topic", None)
        return value if isinstance(value, str) else None

    def field_for(self, role: str) -> str | None:
        value = self.fields.get(role)
        return value if isinstance(value, str) else None

    def merged(self, **overrides: Any) -> OpenOptions:
        """A copy with the non-None `overrides` applied."""
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})


def load_mapping(path: Path) -> OpenOptions:
    """Read a mapping file (JSON, data_schema/mapping.schema.json) into `OpenOptions`."""
    from ..schema import validate_document

    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SchemaError(path, [f"cannot read mapping file as JSON: {exc}"]) from exc
    problems = validate_document(doc, "mapping")
    if problems:
        raise SchemaError(path, problems)
    known = {f.name for f in fields(OpenOptions)}
    values = {k: v for k, v in doc.items() if k in known}
    for key in ("metadata_path", "labels_path"):
        if key in values:
            values[key] = (path.parent / values[key]).resolve()
    return OpenOptions(**values)

"""Cohort manifests (data_schema/cohort_manifest.schema.json): which sessions belong to which subject,
dataset and split. Session paths are resolved against the manifest's folder."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError, SchemaError
from ..schema import validate_document


@dataclass(frozen=True)
class ManifestSession:
    """One session of a cohort manifest, with its path resolved."""

    session_id: str
    subject_id: str
    path: Path
    dataset: int | str | None
    force_setpoint_n: float | None = None
    speed_mm_s: float | None = None


@dataclass(frozen=True)
class Manifest:
    """A cohort manifest (data_schema/cohort_manifest.schema.json)."""

    path: Path
    sessions: tuple[ManifestSession, ...]
    splits: dict[str, list[str]]
    bmi: dict[str, float] = field(default_factory=dict)
    """Body-mass index [kg/m²] of the subjects that have one."""

    def subjects(self, split: str | None = None, dataset: int | str | None = None) -> list[str]:
        """Subject ids of a split (all subjects when None), optionally of one dataset only."""
        ids = {s.subject_id for s in self.sessions if dataset is None or s.dataset == dataset}
        if split is not None:
            if split not in self.splits:
                raise ConfigError(f"{self.path}: no split named {split!r} (splits: {', '.join(self.splits)})")
            ids &= set(self.splits[split])
        return sorted(ids)


def read_manifest(path: str | Path) -> Manifest:
    """Read and check a cohort manifest; session paths are relative to the manifest's folder."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SchemaError(path, [f"cannot read the manifest as JSON: {exc}"]) from exc
    problems = validate_document(doc, "manifest")
    seen: dict[str, str] = {}
    splits = doc.get("splits", {}) if isinstance(doc, dict) else {}
    for name, members in splits.items() if isinstance(splits, dict) else []:
        for subject in members:
            if subject in seen:
                problems.append(f"splits: subject {subject!r} is in both {seen[subject]!r} and {name!r}")
            seen[subject] = name
    if problems:
        raise SchemaError(path, problems)
    sessions = tuple(
        ManifestSession(
            s["session_id"],
            s["subject_id"],
            (path.parent / s["path"]).resolve(),
            s.get("dataset"),
            s.get("force_setpoint_n"),
            s.get("speed_mm_s"),
        )
        for s in doc["sessions"]
    )
    bmi = {s["subject_id"]: float(s["bmi"]) for s in doc.get("subjects", []) if "bmi" in s}
    return Manifest(path, sessions, dict(doc.get("splits", {})), bmi)

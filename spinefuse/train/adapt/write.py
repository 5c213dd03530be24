"""The adapted bundle's folder: the source bundle's files with the chosen adapted checkpoints in place of the
source's, and a bundle.json whose `trained_on` records the source, every recording's role, each stage and
the choice (`train.adapt`)."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ...fusion.bundle import (
    BUNDLE_FILE,
    ModelBundle,
    bundle_files,
    copy_checkpoint,
    models_sha256,
    write_bundle,
)
from ...levels.scheme import TRUSTED_FIRST, Method
from ...notice import SIMULATED
from .config import AdaptConfig
from .pseudo_labels import PseudoLabelled


def write_adapted(
    source: ModelBundle,
    work: Path,
    chosen: str,
    cnn_path: Path,
    us_path: Path,
    recs: Sequence[PseudoLabelled],
    adapt: Sequence[PseudoLabelled],
    val: Sequence[PseudoLabelled],
    split_by: str,
    config: AdaptConfig,
    cnn_doc: dict[str, Any],
    us_doc: dict[str, Any],
    validation: dict[str, Any],
) -> Path:
    """The bundle folder `work/bundle`: the source bundle's files, with the chosen adapted checkpoints in
    place of the source's; returns its bundle.json."""
    doc = source.info
    folder = work / "bundle"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    own = bundle_files(source.root) or set()
    skip = set()
    if doc.frame_cnn_int8:
        skip |= {Path(doc.frame_cnn_int8).parts[0], Path(doc.frame_cnn_int8).with_suffix(".json").name}
    for name in sorted(own - {BUNDLE_FILE} - skip):
        src = source.root / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, folder / name)
    assert doc.frame_cnn is not None
    kept: dict[str, str] = {v: "source" for v in source.localisers}
    kept |= {"frame_cnn": "source", "fusion_design": "source"}
    if chosen != "source":
        copy_checkpoint(cnn_path, folder / doc.frame_cnn)
        kept["frame_cnn"] = "adapted"
    if chosen == "frame CNN + US localiser":
        rel = doc.localisers["us"]
        assert rel is not None
        copy_checkpoint(us_path, folder / rel)
        kept["us"] = "adapted"
    localisers: dict[Method, Path] = {
        v: folder / str(doc.localisers[v]) for v in TRUSTED_FIRST if doc.localisers.get(v)
    }
    simulated = source.trained_on_simulated is True and all(r.simulated for r in (*adapt, *val))
    if chosen == "source":
        simulated = source.trained_on_simulated is True
    record = doc.trained_on.to_dict() if doc.trained_on is not None else {}
    what = "its own models (validation preferred them)" if chosen == "source" else f"the adapted {chosen}"
    description = (
        f"the bundle {source.root} adapted to {len(adapt) + len(val)} unlabelled recording(s) with force "
        f"pseudo-labels; keeps {what}; source: {record.get('description') or 'not recorded'}"
    ) + (f" ({SIMULATED} recordings)" if all(r.simulated for r in recs) else "")
    role = {r.path: "adapt" for r in adapt} | {r.path: "validate" for r in val}
    trained_on = {
        "simulated": simulated,
        "description": description,
        "recipe": config.to_dict(),
        "adapted_from": {
            "bundle": str(source.root.resolve()),
            "models_sha256": models_sha256(source.describe()),
            "created_by": doc.created_by,
            "trained_on": record,
        },
        "labels": "none: the frames were labelled by the source bundle's force-only localiser where it was "
        "confident (pseudo-labels); the figures below are agreement with force, not accuracy",
        "recordings": [r.to_dict() | {"role": role.get(r.path, "left out")} for r in recs],
        "split_by": split_by,
        "subjects": {
            "adapt": sorted({r.subject_id for r in adapt}),
            "validate": sorted({r.subject_id for r in val}),
        },
        "frame_cnn": cnn_doc,
        "us_localiser": us_doc,
        "validation": validation,
        "chosen": chosen,
        "kept": kept,
    }
    return write_bundle(
        folder,
        localisers=localisers,
        settings=source.settings,
        frame_cnn=folder / doc.frame_cnn,
        trained_on=trained_on,
        created_by="spinefuse train adapt",
        ranges=source.trained_ranges,
        design=source.design if doc.fusion_design is not None else None,
    )

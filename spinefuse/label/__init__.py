"""Labelling level extents by hand: the checked label document, the workspace a page edits, the page's server.

`spinefuse label SESSION` opens `open_workspace(SESSION)` in a `LabelServer` on 127.0.0.1; saving writes
the labels sidecar (`document.save_labels`). Per-frame CSV import and export: `document.read_frame_csv`,
`document.extents_from_frames`, `document.frame_csv`.
"""

from __future__ import annotations

from .document import Extent, check_extents, labels_document, labels_path, read_labels, save_labels
from .server import LabelServer
from .workspace import LabelWorkspace, open_workspace

__all__ = [
    "Extent",
    "LabelServer",
    "LabelWorkspace",
    "check_extents",
    "labels_document",
    "labels_path",
    "open_workspace",
    "read_labels",
    "save_labels",
]

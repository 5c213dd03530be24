"""Fixtures of the labelling tests."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture
def recording(labelled_session: Path, tmp_path: Path) -> Path:
    """A copy of the simulated scan in a folder of its own (labels files and drafts are written beside it)."""
    copy = tmp_path / "scan.mcap"
    copy.write_bytes(labelled_session.read_bytes())
    return copy

"""Shared fixtures: the real recordings under ../shared/external (skipped cleanly when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

EXTERNAL = Path(__file__).resolve().parents[1].parent / "shared" / "external"


@pytest.fixture(scope="session")
def external() -> Path:
    """The folder of real recordings nobody on this team wrote; skips the test when it is missing."""
    if not EXTERNAL.is_dir():
        pytest.skip(f"real data folder {EXTERNAL} is absent")
    return EXTERNAL

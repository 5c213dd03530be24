"""One name per progress-callback signature: library functions take the aliases of spinefuse.progress."""

from __future__ import annotations

import re
from pathlib import Path

import spinefuse

PACKAGE = Path(spinefuse.__file__).parent
SIGNATURES = (
    "Callable[[int, int], None]",
    "Callable[[str, int, int], None]",
    "Callable[[float, float], None]",
    "Callable[[str, float, float], None]",
)


def test_no_module_spells_a_progress_signature_or_defines_its_own_alias() -> None:
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        if path.name == "progress.py" and path.parent == PACKAGE:
            continue
        text = path.read_text(encoding="utf-8")
        if any(sig in text for sig in SIGNATURES) or re.search(r"^\w*Progress = ", text, flags=re.M):
            offenders.append(str(path.relative_to(PACKAGE)))
    assert offenders == []

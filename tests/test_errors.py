"""Library code raises the SpinefuseError hierarchy: no bare ValueError or RuntimeError reaches a caller."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import spinefuse
from spinefuse.errors import InputError, SpinefuseError
from spinefuse.levels.segments import frame_accuracy
from spinefuse.sim.display import DisplayConfig

PACKAGE = Path(spinefuse.__file__).parent
INTERNAL = {"io/mcap.py", "io/ros.py"}
"""The recording readers' own parse and payload-decode ValueErrors never leave them: the readers turn them
into RecordingError or DecodeError (with the file's name), which tests/io/test_fuzz_readers.py holds them
to."""


def _bare_raises(path: Path) -> list[int]:
    lines = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Raise) and node.exc is not None:
            exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(exc, ast.Name) and exc.id in ("ValueError", "RuntimeError"):
                lines.append(node.lineno)
    return lines


def test_no_library_module_raises_a_bare_value_or_runtime_error() -> None:
    found = {
        str(p.relative_to(PACKAGE)): lines
        for p in sorted(PACKAGE.rglob("*.py"))
        if str(p.relative_to(PACKAGE)) not in INTERNAL and (lines := _bare_raises(p))
    }
    assert found == {}


def test_input_errors_are_spinefuse_errors_that_stay_value_errors() -> None:
    with pytest.raises(InputError, match="differ in length: 3 vs 2 samples") as caught:
        frame_accuracy(np.array([0, 1, 2]), np.array([0, 1]))
    assert isinstance(caught.value, SpinefuseError) and isinstance(caught.value, ValueError)
    with pytest.raises(SpinefuseError, match=r"jpeg_quality 0 must lie in 1\.\.95"):
        DisplayConfig(jpeg_quality=0)

"""Start-up: `spinefuse --help`, `inspect` and `validate` load no inference runtime (torch, ONNX Runtime,
OpenVINO); those are imported only when frames are scored."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("torch", "torchvision", "onnxruntime", "openvino", "onnx")
CHILD = r"""
import json, sys
from spinefuse_cli.main import app
try:
    app(sys.argv[1:], standalone_mode=False)
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)))
"""


def _modules_after(*args: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, *args], capture_output=True, text=True, check=True, timeout=300
    )
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("command", ["--help", "inspect", "validate"])
def test_commands_that_score_nothing_import_no_inference_runtime(
    command: str, labelled_session: Path
) -> None:
    args = [command] if command.startswith("--") else [command, str(labelled_session)]
    loaded = _modules_after(*args)
    assert "spinefuse_cli" in loaded and "typer" in loaded  # the child really ran the command line
    if command != "--help":
        assert "spinefuse.io.mcap" in loaded  # ... and read the recording
    top = {name.split(".")[0] for name in loaded}
    assert top.isdisjoint(HEAVY), sorted(top & set(HEAVY))


def test_scoring_does_import_them(labelled_session: Path, tiny_bundle: Path, tmp_path: Path) -> None:
    """The check above can fail: `analyze` imports torch (and the backend it runs)."""
    loaded = _modules_after(
        "analyze",
        str(labelled_session),
        "--models",
        str(tiny_bundle),
        "--out",
        str(tmp_path / "r"),
        "--no-reliance",
    )
    assert "torch" in loaded
    assert (tmp_path / "r" / "report.html").is_file()

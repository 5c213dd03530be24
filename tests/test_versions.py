"""`software_versions`: what made a result, without importing anything for it."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version

import numpy as np

from spinefuse import __version__
from spinefuse.versions import software_versions


def test_imported_modules_give_their_own_version_and_missing_ones_say_so() -> None:
    got = software_versions(("numpy", "surely-not-a-package-here"))
    assert got["spinefuse"] == __version__ and got["python"].count(".") == 2
    assert got["numpy"] == np.__version__
    assert got["surely-not-a-package-here"] == "not installed"


def test_a_package_not_imported_is_read_from_its_metadata_without_importing_it() -> None:
    code = (
        "import sys; from spinefuse.versions import software_versions; "
        "v = software_versions(('onnx',)); print(v['onnx'], 'onnx' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    name, imported = out.stdout.split()
    assert name == version("onnx") and imported == "False"

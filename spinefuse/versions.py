"""Versions of the software that made a result, for the provenance of reports, bundles and int8 models."""

from __future__ import annotations

import platform
import sys
from collections.abc import Iterable
from importlib.metadata import PackageNotFoundError, version

from . import __version__


def software_versions(packages: Iterable[str] = ("numpy", "scipy", "torch")) -> dict[str, str]:
    """spinefuse, Python and each of `packages`: an imported module's own version string (torch's names
    its build, e.g. `2.14.1+cu130`), else the installed distribution's, else 'not installed'. Imports
    none of them."""
    out = {"spinefuse": __version__, "python": platform.python_version()}
    for package in packages:
        module = sys.modules.get(package)
        if module is not None and getattr(module, "__version__", None):
            out[package] = str(module.__version__)
            continue
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            out[package] = "not installed"
    return out

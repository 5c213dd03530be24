"""Packages found, not listed: everything the wheel ships is discovered from the tree.

Three folders are installed: `spinefuse/` as `spinefuse`, `cli/` as `spinefuse_cli` and `data_schema/` as
`spinefuse.data_schema`. Every folder under them is a package (with or without `__init__.py`) and every
file in it other than Python source and bytecode is package data, so a new subpackage, model file, schema
or page ships without editing this file. The rest of the metadata is in pyproject.toml.
`tests/test_packaging.py` builds the wheel and checks it against the tree.
"""

from __future__ import annotations

from pathlib import Path

from setuptools import setup

HERE = Path(__file__).resolve().parent
ROOTS = {"spinefuse": "spinefuse", "spinefuse_cli": "cli", "spinefuse.data_schema": "data_schema"}
"""Import name → folder (relative to this file) of each tree the wheel installs."""
SKIPPED_DIRS = {"__pycache__"}
CODE_SUFFIXES = {".py", ".pyc", ".pyo"}


def _shipped(path: Path) -> bool:
    return not path.name.startswith(".") and path.name not in SKIPPED_DIRS


def discover() -> tuple[list[str], dict[str, str], dict[str, list[str]]]:
    """(packages, package_dir, package_data) of every folder and data file under ROOTS."""
    packages: list[str] = []
    package_dir: dict[str, str] = {}
    package_data: dict[str, list[str]] = {}
    for name, folder in ROOTS.items():
        package_dir[name] = folder
        pending = [(name, HERE / folder)]
        while pending:
            package, path = pending.pop()
            packages.append(package)
            data: list[str] = []
            for child in sorted(path.iterdir()):
                if not _shipped(child):
                    continue
                if child.is_dir():
                    if f"{package}.{child.name}" not in ROOTS:
                        pending.append((f"{package}.{child.name}", child))
                elif child.suffix not in CODE_SUFFIXES:
                    data.append(child.name)
            if data:
                package_data[package] = data
    return sorted(packages), package_dir, package_data


if __name__ == "__main__":
    found, dirs, data_files = discover()
    setup(packages=found, package_dir=dirs, package_data=data_files)

"""The wheel holds every module and package-data file of the tree, a new package included, and nothing else.

Built offline (`pip wheel --no-build-isolation`) from a copy of the checkout's files, so that no build/
folder of the checkout leaks into it. `.ci/wheel_check.py` installs the wheel and runs the CLI from it.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
INSTALLED = {"spinefuse": "spinefuse", "cli": "spinefuse_cli", "data_schema": "spinefuse/data_schema"}
"""Folder of the tree → where the wheel puts it."""
PROBE = ("spinefuse/_probe/deep/mod.py", "spinefuse/_probe/deep/table.csv")
"""A package added to the copy (no __init__.py, with a data file): found without listing it anywhere."""


def _copy_checkout(dst: Path) -> None:
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if listed.returncode != 0:
        pytest.skip(f"not a git checkout: {listed.stderr.strip()}")
    for name in filter(None, listed.stdout.split("\0")):
        if (ROOT / name).is_file():
            (dst / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dst / name)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, zipfile.ZipFile]:
    """(the copied tree, its wheel)."""
    work = tmp_path_factory.mktemp("wheel")
    src = work / "src"
    _copy_checkout(src)
    for name in PROBE:
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        (src / name).write_text("x = 1\n" if name.endswith(".py") else "a,b\n")
    pip = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q"]
    done = subprocess.run([*pip, "-w", str(work / "dist"), str(src)], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    (wheel,) = (work / "dist").glob("spinefuse-*.whl")
    return src, zipfile.ZipFile(wheel)


def _tree_files(src: Path) -> set[str]:
    """Every file under the installed folders as the wheel names it (no bytecode, no hidden files)."""
    out: set[str] = set()
    for folder, prefix in INSTALLED.items():
        for path in (src / folder).rglob("*"):
            rel = path.relative_to(src / folder)
            if path.is_file() and "__pycache__" not in rel.parts and not any(p[0] == "." for p in rel.parts):
                out.add(f"{prefix}/{rel.as_posix()}")
    return out


def test_wheel_holds_every_file_of_the_tree_and_nothing_else(built: tuple[Path, zipfile.ZipFile]) -> None:
    src, wheel = built
    shipped = {n for n in wheel.namelist() if ".dist-info/" not in n}
    expected = _tree_files(src)
    assert sorted(expected - shipped) == []  # missing from the wheel
    assert sorted(shipped - expected) == []  # in the wheel but not in the tree (tests, examples, ...)
    for name in (
        "spinefuse/facet/__init__.py",  # left out by the hand-written list this replaced
        "spinefuse/models/default_bundle/bundle.json",
        "spinefuse/models/default_bundle/frame_cnn.safetensors",
        "spinefuse/label/page.html",
        "spinefuse/data_schema/labels.schema.json",
        "spinefuse/data_schema/examples/session.labels.json",
        "spinefuse_cli/main.py",
        *PROBE,
    ):
        assert name in shipped, name
    assert not any(n.startswith(("tests/", "examples/", "cli/", "data_schema/")) for n in shipped)


def test_wheel_metadata_matches_pyproject(built: tuple[Path, zipfile.ZipFile]) -> None:
    _, wheel = built
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    info = next(n for n in wheel.namelist() if n.endswith(".dist-info/METADATA"))
    meta = wheel.read(info).decode().splitlines()
    requires = [Requirement(line.split(":", 1)[1]) for line in meta if line.startswith("Requires-Dist:")]
    core = {str(r) for r in requires if r.marker is None}
    assert core == {str(Requirement(r)) for r in project["dependencies"]}
    assert {m.split(":", 1)[1].strip() for m in meta if m.startswith("Provides-Extra:")} == set(
        project["optional-dependencies"]
    )
    points = wheel.read(info.replace("METADATA", "entry_points.txt")).decode()
    assert f"spinefuse = {project['scripts']['spinefuse']}" in points

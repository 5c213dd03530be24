"""Start-up: `spinefuse --help`, `inspect` and `validate` load no inference runtime (torch, ONNX Runtime,
OpenVINO); those are imported only when frames are scored, and `analyze` with the frame CNN on OpenVINO or
ONNX Runtime from a cached export imports no torch at all (the localisers and preprocessing run in numpy).
The help of every command loads none of the heavy numeric packages either (scipy, matplotlib, pandas): they
are imported where they are used."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from spinefuse.fusion.bundle import SHIPPED_BUNDLE, load_bundle
from spinefuse.models.backends import available, export_onnx

HEAVY = ("torch", "torchvision", "onnxruntime", "openvino", "onnx")
HEAVY_FOR_HELP = (*HEAVY, "scipy", "matplotlib", "pandas")
CHILD = r"""
import json, sys
from spinefuse_cli.main import app
try:
    app(sys.argv[1:], standalone_mode=False)
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)))
"""


EVERY_HELP = r"""
import json, sys
import typer
from spinefuse_cli.main import app

def paths(command, prefix):
    yield prefix
    for name, sub in getattr(command, "commands", {}).items():  # a group's sub-commands
        yield from paths(sub, [*prefix, name])

shown = []
for path in paths(typer.main.get_command(app), []):
    try:
        app([*path, "--help"], standalone_mode=False)
    except SystemExit:
        pass
    shown.append(" ".join(path))
print(json.dumps({"shown": shown, "modules": sorted(sys.modules)}))
"""
"""Shows the help of the program and of every (sub)command in one process, then lists the loaded modules."""


def _child(code: str, *args: str, export_cache: Path | None = None) -> str:
    env = os.environ | ({"SPINEFUSE_EXPORT_CACHE": str(export_cache)} if export_cache else {})
    out = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, check=True, timeout=300, env=env
    )
    return out.stdout.strip().splitlines()[-1]


def _modules_after(*args: str, export_cache: Path | None = None) -> set[str]:
    return set(json.loads(_child(CHILD, *args, export_cache=export_cache)))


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


def test_help_of_every_command_imports_no_heavy_package() -> None:
    doc = json.loads(_child(EVERY_HELP))
    shown = set(doc["shown"])
    # the walk reached the top level, the commands and the sub-commands of the groups
    assert {"", "analyze", "inspect", "capture", "simulate session", "train bundle", "cohort run"} <= shown
    top = {name.split(".")[0] for name in doc["modules"]}
    assert "spinefuse_cli" in top
    assert top.isdisjoint(HEAVY_FOR_HELP), sorted(top & set(HEAVY_FOR_HELP))


def test_scoring_does_import_them(labelled_session: Path, tiny_bundle: Path, tmp_path: Path) -> None:
    """The check above can fail: `analyze` without an export of the frame CNN imports torch (to make one).
    matplotlib is imported by the figure helper (`report.figure_process`), not by the analysing process."""
    loaded = _modules_after(
        "analyze",
        str(labelled_session),
        "--models",
        str(tiny_bundle),
        "--out",
        str(tmp_path / "r"),
        "--no-reliance",
        export_cache=tmp_path / "empty-cache",
    )
    assert "torch" in loaded and "matplotlib" not in loaded
    assert (tmp_path / "r" / "report.html").is_file()
    assert (tmp_path / "r" / "levels.png").read_bytes().startswith(b"\x89PNG")
    assert any((tmp_path / "empty-cache").glob("*/model.onnx"))  # ... and left the export for next time


@pytest.mark.parametrize("backend", [b for b in ("onnxruntime", "openvino") if available(b)])
@pytest.mark.parametrize("bundle", ["tiny", "shipped"])
def test_analyze_from_a_cached_export_imports_no_torch(
    backend: str, bundle: str, labelled_session: Path, tiny_bundle: Path, tmp_path: Path
) -> None:
    root = tiny_bundle if bundle == "tiny" else SHIPPED_BUNDLE
    cache = tmp_path / "cache"
    frame_model = load_bundle(root).frame_model
    assert frame_model is not None
    export_onnx(
        frame_model, frame_model.preprocessing.input_size, cache
    )  # made beforehand, as by a first run
    out = tmp_path / "r"
    loaded = _modules_after(
        "analyze",
        str(labelled_session),
        "--models",
        str(root),
        "--out",
        str(out),
        "--backend",
        backend,
        export_cache=cache,
    )
    assert "spinefuse.fusion.localiser" in loaded and "spinefuse.models.mstcn_numpy" in loaded
    assert {"scipy.signal", "scipy.spatial"}.isdisjoint(loaded)  # the force filters and slerp are numpy
    assert {"torch", "torchvision"}.isdisjoint(name.split(".")[0] for name in loaded)
    report = json.loads((out / "report.json").read_text())
    scoring = report["signals"]["us"]["config"]["scoring"]
    assert scoring["backend"] == backend and not scoring["backend_note"]  # the frame CNN ran on it
    stages = report["timings_s"]  # every stage of the process, start-up and report included, in order
    order = ["startup", "imports", "load_models", "open", "signals", "localise", "report.figure", "report"]
    assert [k for k in stages if k in order] == order and all(stages[k] >= 0 for k in order)
    assert stages["report"] >= stages["report.figure"]
    ran = [m for m in report["methods"].values() if m["ran"]]  # the localisers localised
    assert ran and all(len(m["classes"]) > 10 for m in ran)
    if bundle == "shipped":
        assert len(ran) == 3 and report["methods"]["fusion"]["levels"]


RUN = r"""
import json, sys
from spinefuse_cli.main import run
sys.argv = ["spinefuse", *sys.argv[1:]]
try:
    run()
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)))
"""
"""What the `spinefuse` script does, then the loaded modules."""


def test_analyze_help_from_the_entry_point_loads_only_its_command() -> None:
    """`spinefuse analyze --help` imports the analyze command's module and nothing numeric: no numpy, no
    reader, no simulator or trainer (the other commands' modules), no jsonschema."""
    loaded = set(json.loads(_child(RUN, "analyze", "--help")))
    assert "spinefuse_cli.analyze" in loaded  # it ran
    unwanted = {"numpy", "scipy", "matplotlib", "jsonschema", "pandas", *HEAVY}
    assert {m.split(".")[0] for m in loaded}.isdisjoint(unwanted), sorted(
        {m.split(".")[0] for m in loaded} & unwanted
    )
    others = {"spinefuse_cli.simulate", "spinefuse_cli.train", "spinefuse_cli.facet", "spinefuse_cli.capture"}
    assert loaded.isdisjoint(others | {"spinefuse.sim", "spinefuse.train", "spinefuse.io"})


def test_inspect_from_the_entry_point_needs_no_scipy_for_the_force_convention(labelled_session: Path) -> None:
    """`inspect` decides the force convention (band filters, slerp of the pose) in numpy and imports no
    other command's module."""
    loaded = set(json.loads(_child(RUN, "inspect", str(labelled_session))))
    assert "spinefuse.signals.force" in loaded and "spinefuse.io.mcap" in loaded  # it inspected
    assert loaded.isdisjoint(
        {"scipy.signal", "scipy.spatial", "matplotlib", "spinefuse.sim", "spinefuse.train"}
    )


def test_the_whole_app_still_has_every_command() -> None:
    """`app` (built on first access) and the one-command trees `run` builds agree on the commands."""
    import typer

    from spinefuse_cli.main import app, build_app

    every = set(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    assert {"analyze", "inspect", "validate", "version", "cohort", "simulate", "train", "label"} <= every
    one = set(typer.main.get_command(build_app("analyze")).commands)  # type: ignore[attr-defined]
    assert one == {"analyze", "inspect", "validate", "version"}

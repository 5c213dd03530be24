"""The wheel, installed where the checkout cannot be imported: build it, install it, run the CLI from it.

Run by .ci/run after the test suite, with the interpreter of the tested environment (.venv):

1. builds the wheel from a copy of the checkout's files (tracked and untracked, not ignored);
2. makes a fresh virtual environment and installs the wheel into it without its dependencies;
3. gives that environment the wheel's declared dependencies, and nothing else: the distributions of the
   wheel's `Requires-Dist` closure, linked from the tested environment (reinstalling torch and the rest
   from the registry would take minutes); `pip check` then verifies every requirement is met;
4. from a folder outside the checkout, with no user bundle: imports every module of the wheel and checks
   each comes from the new environment, asks every command for `--help`, reads the package data, and runs
   one command of each group (simulate, validate, inspect, analyze with the shipped bundle, cohort, train,
   label, facet and `reproduce --quick` only up to their start).

Exit status 0 when everything passed; prints what failed otherwise.
"""

from __future__ import annotations

import importlib.metadata as md
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None, timeout: float = 300) -> str:
    """Run `cmd`; its output, or exit with it when it fails."""
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        sys.exit(f"FAILED ({done.returncode}): {' '.join(cmd)}\n{done.stdout[-4000:]}\n{done.stderr[-4000:]}")
    return done.stdout + done.stderr


def build_wheel(work: Path) -> Path:
    """The wheel of the checkout's files (a copy, so that no old build/ folder leaks into it)."""
    listed = _run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], ROOT)
    src = work / "src"
    for name in filter(None, listed.split("\0")):
        path = ROOT / name
        if path.is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, src / name)
    dist = work / "dist"
    pip = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q"]
    _run([*pip, "-w", str(dist), str(src)], work)
    (wheel,) = dist.glob("spinefuse-*.whl")
    return wheel


def dependency_closure(wheel: Path) -> list[md.Distribution]:
    """The installed distributions the wheel's requirements need, transitively (markers evaluated)."""
    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        requires = [
            line.split(":", 1)[1].strip()
            for line in z.read(meta).decode().splitlines()
            if line.startswith("Requires-Dist:")
        ]
    found: dict[str, md.Distribution] = {}
    pending = [(r, "") for r in requires]
    while pending:
        text, extra = pending.pop()
        req = Requirement(text)
        marker_env = {k: str(v) for k, v in default_environment().items()} | {"extra": extra}
        if req.marker is not None and not req.marker.evaluate(marker_env):
            continue
        name = canonicalize_name(req.name)
        if name in found:
            continue
        try:
            dist = md.distribution(req.name)
        except md.PackageNotFoundError:
            sys.exit(f"FAILED: {req.name} (required by the wheel's closure) is not installed in {sys.prefix}")
        found[name] = dist
        for sub in dist.requires or []:
            pending.extend((sub, e) for e in ("", *req.extras))
    return list(found.values())


def link_dependencies(dists: list[md.Distribution], target: Path) -> int:
    """Link each distribution's top-level files and folders (and its .dist-info) into `target`."""
    target.mkdir(parents=True)
    tops: set[Path] = set()
    for dist in dists:
        base = Path(str(dist.locate_file("")))
        for f in dist.files or []:
            parts = Path(f).parts
            if parts and parts[0] != ".." and (base / parts[0]).exists():
                tops.add(base / parts[0])
    for top in tops:
        (target / top.name).symlink_to(top)
    return len(tops)


def make_env(work: Path, wheel: Path) -> Path:
    """A fresh venv holding the wheel and, linked, its dependency closure; returns its bin/."""
    base = getattr(sys, "_base_executable", sys.executable)
    venv = work / "venv"
    _run([base, "-m", "venv", "--without-pip", str(venv)], work)
    python = venv / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--python", str(python)]
    _run([*pip, "install", "--no-deps", "--no-index", "-q", str(wheel)], work)
    site = Path(
        _run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], work).strip()
    )
    deps = work / "deps"
    n = link_dependencies(dependency_closure(wheel), deps)
    (site / "_spinefuse_dependencies.pth").write_text(f"import site; site.addsitedir({str(deps)!r})\n")
    _run([*pip, "check"], work)
    print(f"  environment: {venv} (wheel + {n} linked entries of its dependencies)")
    return venv / "bin"


CHECK = r"""
import importlib, pkgutil, sys
from pathlib import Path
import typer
from typer.testing import CliRunner
import spinefuse, spinefuse_cli
from spinefuse_cli.main import app

prefix, checkout = Path(sys.prefix).resolve(), Path(sys.argv[1]).resolve()
modules = []
for package in (spinefuse, spinefuse_cli):
    modules.append(package.__name__)
    modules += [m.name for m in pkgutil.walk_packages(package.__path__, package.__name__ + ".")]
for name in modules:
    module = importlib.import_module(name)
    where = Path(module.__file__ or module.__path__[0]).resolve()
    assert where.is_relative_to(prefix) and not where.is_relative_to(checkout), (name, where)
command = typer.main.get_command(app)
paths = []
def walk(cmd, path):
    paths.append(path)
    for name, sub in getattr(cmd, "commands", {}).items():
        walk(sub, [*path, name])
walk(command, [])
for path in paths:
    result = CliRunner().invoke(app, [*path, "--help"])
    assert result.exit_code == 0 and "Usage" in result.output, (path, result.output)
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.schema import load_schema
assert (SHIPPED_BUNDLE / "bundle.json").is_file() and SHIPPED_BUNDLE.is_relative_to(prefix)
for kind in ("labels", "metadata"):
    load_schema(kind)
from spinefuse.label.server import _page
assert b"<html" in _page().lower()
print(f"  {len(modules)} modules imported, {len(paths)} commands' --help, package data read")
"""


def smoke(bin_dir: Path, work: Path) -> None:
    """From a folder outside the checkout, with no bundle of the user's: the checks above."""
    run_dir = work / "run"
    run_dir.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SPINEFUSE_MODELS", "VIRTUAL_ENV")}
    env |= {"HOME": str(work / "home"), "XDG_CACHE_HOME": str(work / "cache"), "MPLBACKEND": "Agg"}
    env["PYTHONUNBUFFERED"] = "1"  # output read while the command runs
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    sf = str(bin_dir / "spinefuse")

    def step(what: str, cmd: list[str], expect: int = 0, timeout: float = 300) -> str:
        start = time.perf_counter()
        done = subprocess.run(cmd, cwd=run_dir, env=env, capture_output=True, text=True, timeout=timeout)
        out = done.stdout + done.stderr
        if done.returncode != expect or "Traceback" in out:
            sys.exit(f"FAILED ({done.returncode}, expected {expect}): {' '.join(cmd)}\n{out[-4000:]}")
        print(f"  {what}: {time.perf_counter() - start:.1f} s")
        return out

    def until(what: str, cmd: list[str], ready: Callable[[str], bool], timeout: float = 120) -> str:
        """Start `cmd`, wait until `ready(output so far)`, then press Ctrl-C; its output."""
        start = time.perf_counter()
        log = run_dir / f"{cmd[1]}.log"
        with log.open("w") as sink:
            # SIGINT at its default in the child, so that Python turns it into KeyboardInterrupt: a CI that
            # runs this as a background job hands its children SIGINT ignored, and Ctrl-C would do nothing
            proc = subprocess.Popen(
                cmd,
                cwd=run_dir,
                env=env,
                stdout=sink,
                stderr=subprocess.STDOUT,
                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
            )
            while proc.poll() is None and not ready(log.read_text()):
                if time.perf_counter() - start > timeout:
                    proc.kill()
                    sys.exit(f"FAILED: {' '.join(cmd)} not ready after {timeout:.0f} s\n{log.read_text()}")
                time.sleep(0.5)
            if proc.poll() is not None:
                sys.exit(f"FAILED ({proc.returncode}): {' '.join(cmd)} stopped\n{log.read_text()[-4000:]}")
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
        print(f"  {what}: {time.perf_counter() - start:.1f} s")
        return log.read_text()

    step("spinefuse --help", [sf, "--help"])
    step("modules, --help of every command, package data", [str(bin_dir / "python"), "-c", CHECK, str(ROOT)])
    step("simulate session", [sf, "simulate", "session", "--out", "s.mcap", "--frame-size", "64x48"])
    step("validate", [sf, "validate", "s.mcap"])
    step("inspect", [sf, "inspect", "s.mcap", "--json"])
    step("analyze (shipped bundle)", [sf, "analyze", "s.mcap", "--out", "report"])
    assert "shipped with spinefuse" in (run_dir / "report" / "report.json").read_text()
    tiny = ["--datasets", "1", "--subjects", "1", "--frame-size", "48x36"]
    step("simulate cohort", [sf, "simulate", "cohort", "--out", "cohort", *tiny])
    step("cohort run", [sf, "cohort", "run", "cohort/cohort.manifest.json", "--out", "cohort-run"])
    label = [sf, "label", "s.mcap", "--port", "0", "--no-browser"]
    out = until("label (served, then Ctrl-C)", label, lambda text: "Labelling s.mcap at http" in text)
    assert "levels start from the labels in the recording" in out and "saved 0 time(s)" in out, out
    out = step("facet (no checkpoint)", [sf, "facet", "s.mcap", "--model", "none.safetensors"], expect=1)
    assert "Error" in out, out
    step("train facet (no manifest)", [sf, "train", "facet", "absent.json", "--out", "f"], expect=1)
    # `reproduce --quick` takes ~20 min: it must start and write its first simulated session.
    data = run_dir / "r" / "data"
    reproduce = [sf, "reproduce", "--quick", "--out", "r"]
    out = until("reproduce --quick (until its first session)", reproduce, lambda _: any(data.rglob("*.mcap")))
    assert "ModuleNotFoundError" not in out and "ImportError" not in out, out


def main() -> None:
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="spinefuse-wheel-") as tmp:
        work = Path(tmp)
        wheel = build_wheel(work)
        size = wheel.stat().st_size / 1e6
        print(f"wheel: {wheel.name} ({size:.1f} MB) in {time.perf_counter() - start:.1f} s")
        bin_dir = make_env(work, wheel)
        print(f"installed in {time.perf_counter() - start:.1f} s")
        smoke(bin_dir, work)
    print(f"wheel check passed in {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()

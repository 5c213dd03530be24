"""Start-up of the command line: `spinefuse --help`, `inspect`, `validate` in fresh processes, against a
baseline revision in the same run.

    python benchmarks/bench_startup.py [--repeat 5] [--baseline REV] [--workdir DIR] [--out r.json]

Each command runs in a fresh interpreter (`python -c "... spinefuse_cli.main.run()"`, what the `spinefuse`
script does), `--repeat` times, interleaved with the baseline's run of the same command; the best wall time
of each is reported, with the heavy packages (scipy, matplotlib, pandas, torch, ONNX Runtime, OpenVINO)
each command left imported. `python -c pass` is the interpreter's own floor. `--baseline REV` (a git
revision of this repository, e.g. `main` or `HEAD~3`) is exported with `git archive` into the work folder
and run from there with the same interpreter and packages; without it only this tree is measured. The
recording read by `inspect` and `validate` is a small SIMULATED session (128×96 frames, ~14 s), made once
in `--workdir`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("scipy", "matplotlib", "pandas", "torch", "onnxruntime", "openvino")
PROBE = r"""
import atexit, json, os, sys
def _heavy():
    heavy = {m.split(".")[0] for m in sys.modules} & set(os.environ["BENCH_HEAVY"].split(","))
    with open(os.environ["BENCH_MODULES"], "w") as f:
        json.dump(sorted(heavy), f)
atexit.register(_heavy)
"""
"""Run first in each measured process: at exit it writes which heavy packages were imported."""
RUN = PROBE + 'from spinefuse_cli.main import run\nsys.argv = ["spinefuse", *sys.argv[1:]]\nrun()\n'
"""What the `spinefuse` script does, after `PROBE`."""


def baseline_tree(rev: str, workdir: Path) -> Path:
    """`rev` of this repository exported into `workdir`, with a folder to put first on PYTHONPATH that maps
    `spinefuse` and `spinefuse_cli` onto it; returns that folder."""
    sha = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", rev], capture_output=True, text=True, check=True
    ).stdout.strip()
    tree = workdir / f"baseline-{sha[:12]}"
    path = tree / "path"
    if not path.is_dir():
        archive = workdir / f"{sha}.tar"
        subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), sha], check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(tree / "src", filter="data")
        archive.unlink()
        path.mkdir()
        (path / "spinefuse").symlink_to(tree / "src" / "spinefuse")
        (path / "spinefuse_cli").symlink_to(tree / "src" / "cli")
    return path


def small_session(workdir: Path) -> Path:
    path = workdir / "small-128x96.mcap"
    if not path.is_file():
        subprocess.run(
            [sys.executable, "-c", RUN, "simulate", "session", "--out", str(path), "--frame-size", "128x96"],
            env=os.environ | {"BENCH_MODULES": os.devnull, "BENCH_HEAVY": ""},
            check=True,
            capture_output=True,
        )
    return path


def timed(args: list[str], pythonpath: Path | None, workdir: Path) -> tuple[float, list[str]]:
    """Wall time [s] of one fresh process running `args`, and the heavy packages it had imported."""
    modules = workdir / "modules.json"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env |= {"BENCH_MODULES": str(modules), "BENCH_HEAVY": ",".join(HEAVY)}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, *args], env=env, cwd=workdir, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode not in (0, 2):  # validate exits 2 on a recording with errors
        raise SystemExit(f"{' '.join(args[-3:])} failed ({done.returncode}): {done.stderr[-1000:]}")
    heavy = json.loads(modules.read_text()) if modules.is_file() else []
    modules.unlink(missing_ok=True)
    return wall, heavy


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--baseline", help="git revision to compare with, e.g. main")
    parser.add_argument(
        "--workdir", type=Path, default=Path(tempfile.gettempdir()) / "spinefuse-bench-startup"
    )
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    workdir = args.workdir.resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    session = str(small_session(workdir))
    trees: dict[str, Path | None] = {"this tree": None}
    if args.baseline:
        trees = {f"baseline {args.baseline}": baseline_tree(args.baseline, workdir), **trees}
    commands = {
        "python -c pass": ["-c", "pass"],
        "import spinefuse_cli.main": ["-c", PROBE + "import spinefuse_cli.main\n"],
        "spinefuse --help": ["-c", RUN, "--help"],
        "spinefuse analyze --help": ["-c", RUN, "analyze", "--help"],
        "spinefuse inspect S": ["-c", RUN, "inspect", session],
        "spinefuse validate S": ["-c", RUN, "validate", session],
    }
    best: dict[str, dict[str, float]] = {c: {t: float("inf") for t in trees} for c in commands}
    heavy: dict[str, dict[str, list[str]]] = {c: {} for c in commands}
    for _ in range(args.repeat):
        for name, command in commands.items():
            for tree, pythonpath in trees.items():
                wall, loaded = timed(command, pythonpath, workdir)
                best[name][tree] = min(best[name][tree], wall)
                heavy[name][tree] = loaded
    print(f"best of {args.repeat} fresh processes, wall [s] (load average {os.getloadavg()[0]:.1f})")
    print("| command | " + " | ".join(trees) + (" | ratio |" if len(trees) > 1 else ""))
    for name in commands:
        cells = [f"{best[name][t]:.3f} ({', '.join(heavy[name][t]) or '-'})" for t in trees]
        first = next(iter(trees))
        ratio = [f"{best[name][first] / best[name]['this tree']:.2f}x"] if len(trees) > 1 else []
        print(f"| `{name}` | " + " | ".join(cells + ratio) + " |")
    if args.out:
        doc: dict[str, Any] = {"repeat": args.repeat, "best_wall_s": best, "heavy_imported": heavy}
        args.out.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()

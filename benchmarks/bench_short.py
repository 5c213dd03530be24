"""Short recordings and cohorts: the whole `spinefuse analyze` process beside its fixed costs, and
`spinefuse cohort run` with 1 and 2 workers, as ratios measured in the same run.

    python benchmarks/bench_short.py [--seconds 10,30,60] [--sizes 192x160,800x600] [--repeat 2]
        [--sessions 20] [--cohort-size 192x160] [--workers 2] [--skip-cohort] [--baseline REV]
        [--workdir DIR] [--out r.json]

1. Fixed costs, each a fresh process, best of `--repeat`: the interpreter (`python -c pass`),
   `spinefuse --help`, `spinefuse analyze --help`, `spinefuse inspect` of the 10-s 192×160 session.
2. `spinefuse analyze S --out R` (the shipped bundle, default options) of a SIMULATED session of each
   `--seconds` × `--sizes` (20 mm/s, 30 fps, F/T 500 Hz, pose 100 Hz; `bench_analyze.simulate`), a fresh
   process each, best of `--repeat`, the runs interleaved; its wall time against the recording's duration,
   and the stages of its report.json `timings_s` (start-up, imports, models, open, signals, frame scoring,
   localisers, report files). Whatever the process spent outside those (interpreter start and exit,
   writing the folder) is `other`.
3. `spinefuse cohort run MANIFEST --out O --workers W --no-report` on `--sessions` short SIMULATED
   sessions (one per subject, 10 N, 20 mm/s, ~12 s of scan, `--cohort-size` frames), W = 1 and
   `--workers`, each into a fresh folder (nothing cached), in fresh processes, alternating; speed-up =
   wall(1) / wall(W). The per-session results of the two runs are compared (`bench_cohort.compare_results`).

`--baseline REV` (a git revision, e.g. `HEAD`) runs every process of (1)–(3) from `git archive REV` as
well (`bench_startup.baseline_tree`: same interpreter and packages), interleaved with this tree's, and
prints the ratios baseline / this tree.

Targets (printed as `TARGET MISSED: ...`): `inspect` and `analyze --help` ≤ 0.5 s; the whole analyze of
the 10-s 192×160 session ≤ 0.15× its duration, of the 60-s 800×600 one ≤ 0.05×; the cohort with 2
workers ≥ 1.8× one worker. The load average is recorded before and after: on a shared machine absolute
times are noisy, and a second worker cannot pay while other jobs hold the cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench_analyze import simulate
from bench_cohort import compare_results, make_cohort, results_of
from bench_startup import baseline_tree
from common import report_targets

GENERATOR_VERSION = 1
RUN = 'import sys\nfrom spinefuse_cli.main import run\nsys.argv = ["spinefuse", *sys.argv[1:]]\nrun()\n'
"""What the `spinefuse` script does."""
FIXED_STAGES = ("startup", "imports", "load_models", "report")
STAGES = ("open", "signals.force_signal", "signals.frame_scoring", "hash", "localise", "report.figure")


def timed(args: list[str], env: dict[str, str], cwd: Path) -> tuple[float, float]:
    """Wall time and CPU time (user + system, its children included) [s] of one fresh process
    `python args`, which must succeed. On a loaded machine the CPU time is the steadier of the two."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, *args], env=env, cwd=cwd, capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(args[-4:])} failed ({done.returncode}): {done.stderr[-1500:]}")
    return elapsed, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def wall(args: list[str], env: dict[str, str], cwd: Path) -> float:
    """Wall time [s] of one fresh process `python args` (it must succeed)."""
    return timed(args, env, cwd)[0]


def analyze_once(session: Path, out: Path, env: dict[str, str], cwd: Path) -> dict[str, Any]:
    """One `spinefuse analyze` process: wall time, duration, and report.json's stage times."""
    elapsed, cpu = timed(["-c", RUN, "analyze", str(session), "--out", str(out)], env, cwd)
    doc = json.loads((out / "report.json").read_text())
    stages = {k: float(v) for k, v in doc["timings_s"].items()}
    counted = sum(stages.get(k, 0.0) for k in ("startup", "imports", "load_models", "open", "signals"))
    counted += sum(stages.get(k, 0.0) for k in ("localise", "report"))
    duration = float(doc["session"]["duration_s"])
    return {
        "wall_s": elapsed,
        "cpu_s": cpu,
        "duration_s": duration,
        "rtf": elapsed / duration,
        "stages_s": stages,
        "other_s": elapsed - counted,
    }


def cohort_once(
    manifest: Path, out: Path, workers: int, env: dict[str, str], cwd: Path
) -> tuple[float, float]:
    """Wall and CPU time [s] of one `spinefuse cohort run` process (its workers' CPU included)."""
    args = ["-c", RUN, "cohort", "run", str(manifest), "--out", str(out), "--workers", str(workers)]
    return timed([*args, "--no-report"], env, cwd)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", default="10,30,60")
    parser.add_argument("--sizes", default="192x160,800x600")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--cohort-size", default="192x160")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--skip-cohort", action="store_true")
    parser.add_argument("--baseline", help="git revision to compare with, e.g. HEAD")
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "spinefuse-bench-short")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    root = args.workdir.resolve()
    root.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    trees: dict[str, dict[str, str]] = {"this tree": env}
    if args.baseline:
        path = baseline_tree(args.baseline, root)
        trees = {f"baseline {args.baseline}": env | {"PYTHONPATH": str(path)}, **trees}
    results: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_before": os.getloadavg()},
        "sessions": {},
        "fixed": {},
        "analyze": {},
        "missed": [],
    }
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes.split(",")]
    lengths = [float(s) for s in args.seconds.split(",")]
    sessions: dict[str, Path] = {}
    for seconds in lengths:
        for w, h in sizes:
            name = f"{seconds:g} s {w}x{h}"
            path = root / f"session-{seconds:g}s-{w}x{h}-v{GENERATOR_VERSION}.mcap"
            generated = simulate(path, seconds, (w, h))
            sessions[name] = path
            results["sessions"][name] = {"mib": path.stat().st_size / 2**20, "generated_s": generated}
            print(f"session {name}: {path.stat().st_size / 2**20:.0f} MiB (generated in {generated:.1f} s)")
    short = sessions.get(f"{min(lengths):g} s {sizes[0][0]}x{sizes[0][1]}")

    fixed = {
        "python -c pass": ["-c", "pass"],
        "spinefuse --help": ["-c", RUN, "--help"],
        "spinefuse analyze --help": ["-c", RUN, "analyze", "--help"],
    }
    if short is not None:
        fixed["spinefuse inspect (short session)"] = ["-c", RUN, "inspect", str(short)]
    best_fixed = {t: {name: float("inf") for name in fixed} for t in trees}
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {t: {name: [] for name in sessions} for t in trees}
    for k in range(args.repeat):
        for name, command in fixed.items():
            for tree, tree_env in trees.items():
                best_fixed[tree][name] = min(best_fixed[tree][name], wall(command, tree_env, root))
        for name, path in sessions.items():
            for tree, tree_env in trees.items():
                out = root / f"report-{name.replace(' ', '-')}-{tree.replace(' ', '-')}-{k}"
                runs[tree][name].append(analyze_once(path, out, tree_env, root))
    results["fixed"] = best_fixed
    mine = best_fixed["this tree"]
    print(f"\nfixed costs, best of {args.repeat} fresh processes [s]:")
    for name in fixed:
        cells = [f"{best_fixed[t][name]:.3f}" for t in trees]
        ratio = f" ({best_fixed[next(iter(trees))][name] / mine[name]:.2f}x)" if len(trees) > 1 else ""
        print(f"  {name}: " + " -> ".join(cells) + ratio)
    for name in ("spinefuse analyze --help", "spinefuse inspect (short session)"):
        if name in mine and mine[name] > 0.5:
            results["missed"].append(f"{name}: {mine[name]:.3f} s > 0.5 s")

    head = " | ".join((*FIXED_STAGES, *STAGES))
    print(f"\n| tree | session | process wall [s] | × duration | CPU [s] | {head} | other |")
    for tree in trees:
        for name, taken in runs[tree].items():
            best = min(taken, key=lambda r: r["wall_s"])
            results["analyze"].setdefault(tree, {})[name] = {
                "best": best,
                "walls_s": [r["wall_s"] for r in taken],
            }
            cells = [f"{best['stages_s'].get(k, float('nan')):.3f}" for k in (*FIXED_STAGES, *STAGES)]
            print(
                f"| {tree} | {name} | {best['wall_s']:.2f} | {best['rtf']:.3f} | {best['cpu_s']:.2f} | "
                + " | ".join(cells)
                + f" | {best['other_s']:.3f} |"
            )
    if len(trees) > 1:
        base = results["analyze"][next(iter(trees))]
        for name in sessions:
            ours = results["analyze"]["this tree"][name]["best"]
            ratio = base[name]["best"]["wall_s"] / ours["wall_s"]
            cpu_ratio = min(r["cpu_s"] for r in runs[next(iter(trees))][name]) / min(
                r["cpu_s"] for r in runs["this tree"][name]
            )
            results.setdefault("speedup_vs_baseline", {})[name] = {"wall": ratio, "cpu": cpu_ratio}
            print(f"analyze {name}: baseline / this tree = {ratio:.2f}x wall, {cpu_ratio:.2f}x CPU")
    for name, limit in ((f"{min(lengths):g} s 192x160", 0.15), ("60 s 800x600", 0.05)):
        if name in results["analyze"]["this tree"]:
            rtf = results["analyze"]["this tree"][name]["best"]["rtf"]
            results.setdefault("targets", {})[f"analyze {name} x duration"] = rtf
            if rtf > limit:
                results["missed"].append(f"analyze {name}: {rtf:.3f}x duration > {limit}")

    if not args.skip_cohort:
        w, h = (int(v) for v in args.cohort_size.lower().split("x"))
        cohort_root = root / f"cohort-{args.sessions}-{w}x{h}-v{GENERATOR_VERSION}"
        manifest = cohort_root / "cohort.manifest.json"  # what simulate_cohort writes
        if not manifest.is_file():
            start = time.perf_counter()
            manifest = make_cohort(cohort_root, args.sessions, (w, h))
            results["cohort_generated_s"] = time.perf_counter() - start
        counts = (1, args.workers)
        walls = {(t, w): [] for t in trees for w in counts}  # type: dict[tuple[str, int], list[float]]
        cpus = {(t, w): [] for t in trees for w in counts}  # type: dict[tuple[str, int], list[float]]
        outs: dict[tuple[str, int], Path] = {}
        for k in range(args.repeat):
            for tree, tree_env in trees.items():
                for workers in counts if k % 2 == 0 else counts[::-1]:
                    out = root / f"cohort-out-{tree.replace(' ', '-')}-{workers}-{k}"
                    if out.exists():
                        subprocess.run(["rm", "-rf", str(out)], check=True)
                    elapsed, cpu = cohort_once(manifest, out, workers, tree_env, root)
                    walls[tree, workers].append(elapsed)
                    cpus[tree, workers].append(cpu)
                    outs[tree, workers] = out
                    print(
                        f"cohort run, {tree}, {workers} worker(s): {elapsed:.1f} s wall, {cpu:.1f} s CPU",
                        flush=True,
                    )
        results["cohort"] = {"sessions": args.sessions, "frame_size": [w, h], "trees": {}}
        for tree in trees:
            one, many = min(walls[tree, 1]), min(walls[tree, args.workers])
            compared = compare_results(results_of(outs[tree, 1]), results_of(outs[tree, args.workers]))
            results["cohort"]["trees"][tree] = {
                "walls_s": {str(c): walls[tree, c] for c in counts},
                "cpu_s": {str(c): cpus[tree, c] for c in counts},
                "sessions_per_min": {str(c): 60 * args.sessions / min(walls[tree, c]) for c in counts},
                "speedup": one / many,
                "compared": compared,
            }
            print(
                f"cohort of {args.sessions} sessions ({w}x{h}), {tree}: 1 worker {one:.1f} s "
                f"({60 * args.sessions / one:.1f} sessions/min), {args.workers} workers {many:.1f} s "
                f"({60 * args.sessions / many:.1f} sessions/min): {one / many:.2f}x; CPU "
                f"{min(cpus[tree, 1]):.1f} / {min(cpus[tree, args.workers]):.1f} s; "
                f"{len(compared['differing'])}/{compared['sessions']} sessions differ "
                f"(max confidence difference {compared['max_confidence_diff']:.2g})"
            )
        if len(trees) > 1:
            base = next(iter(trees))
            same = compare_results(results_of(outs[base, 1]), results_of(outs["this tree", 1]))
            results["cohort"]["baseline_vs_this_tree"] = same
            print(
                f"cohort, 1 worker: baseline / this tree = "
                f"{min(walls[base, 1]) / min(walls['this tree', 1]):.2f}x; "
                f"{len(same['differing'])}/{same['sessions']} sessions differ between the trees "
                f"(max confidence difference {same['max_confidence_diff']:.2g})"
            )
        speedup = results["cohort"]["trees"]["this tree"]["speedup"]
        if args.workers == 2 and speedup < 1.8:
            results["missed"].append(f"cohort: 2 workers {speedup:.2f}x one worker < 1.8")

    results["machine"]["load_after"] = os.getloadavg()
    print(
        "load average (1, 5, 15 min): before "
        + ", ".join(f"{v:.1f}" for v in results["machine"]["load_before"])
        + "; after "
        + ", ".join(f"{v:.1f}" for v in results["machine"]["load_after"])
    )
    report_targets(results, args.out)


if __name__ == "__main__":
    main()

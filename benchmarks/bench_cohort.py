"""`spinefuse cohort run` throughput: 1 vs 2 local workers, and a Dask LocalCluster vs the local pool.

    python benchmarks/bench_cohort.py [--sessions 50] [--frame-size 64x48] [--workers 2] [--out r.json]

`--sessions` small SIMULATED sessions (one per subject, 10 N, 20 mm/s, ~12 s of scan, frames of
`--frame-size`) are analysed with a bundle of the real architectures with untrained weights (ResNet18 at
64 px, the paper's MS-TCNs: the weights do not change the cost), default analysis options, each run into a
fresh output folder (cold cache):

1. serial: `run_cohort(workers=1)` in this process, torch on every core;
2. local pool: `run_cohort(workers=W)` (spawned processes, each loading the models once, cores / W torch
   threads each): speed-up = serial wall / pool wall;
3. Dask: a `distributed.LocalCluster(n_workers=W, threads_per_worker=1)` started beforehand (its start-up
   reported, not counted), `run_cohort(scheduler=cluster)`: overhead = Dask wall / pool wall;
4. a rerun of (1)'s folder, where every session is cached (hashing the inputs and checking the keys).

The per-session results (`result.json`: scores, levels) of the three cold runs are compared. Measurements,
not tests: a ratio is printed whatever it is. On a loaded machine the absolute times are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

from common import make_bundle


def make_cohort(root: Path, n: int, frame_size: tuple[int, int]) -> Path:
    from spinefuse.sim.cohort import CohortSpec, simulate_cohort

    spec = CohortSpec(datasets=(2,), subjects={2: n}, setpoints_n=(10.0,), speeds_mm_s=(20.0,))
    return simulate_cohort(
        root, spec=spec, frame_size=frame_size, seed=11, workers=min(2, os.cpu_count() or 1)
    )


def results_of(out: Path) -> dict[str, Any]:
    """Per session: `result.json` (every method's scores and levels)."""
    return {
        p.parent.name: json.loads(p.read_text()) for p in sorted((out / "sessions").glob("*/result.json"))
    }


def compare_results(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """How two runs' results differ: sessions whose levels (names and extents) or scores differ, and the
    largest confidence difference. Torch on other thread counts differs in the last bits, which can flip an
    argmax where two classes are nearly tied (untrained weights are nearly tied everywhere)."""
    differing, worst = [], 0.0
    for sid in sorted(set(a) | set(b)):
        ma, mb = a.get(sid, {}).get("methods", {}), b.get(sid, {}).get("methods", {})
        same = ma.keys() == mb.keys()
        for v in ma.keys() & mb.keys():
            la = {x["level"]: x for x in ma[v]["levels"]}
            lb = {x["level"]: x for x in mb[v]["levels"]}
            same &= la.keys() == lb.keys() and ma[v].get("scores") == mb[v].get("scores")
            for k in la.keys() & lb.keys():
                same &= (la[k]["start_mm"], la[k]["end_mm"]) == (lb[k]["start_mm"], lb[k]["end_mm"])
                worst = max(worst, abs(la[k]["confidence"] - lb[k]["confidence"]))
        if not same:
            differing.append(sid)
    return {"sessions": len(set(a) | set(b)), "differing": differing, "max_confidence_diff": worst}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sessions", type=int, default=50)
    parser.add_argument("--frame-size", default="64x48")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    width, height = (int(v) for v in args.frame_size.lower().split("x"))

    from distributed import Client, LocalCluster

    from spinefuse.cohort import run_cohort

    results: dict[str, Any] = {
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "sessions": args.sessions,
        "frame_size": [width, height],
        "workers": args.workers,
        "runs": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        manifest = make_cohort(root / "cohort", args.sessions, (width, height))
        results["simulate_s"] = time.perf_counter() - t0
        bundle = make_bundle(root / "bundle")

        def timed(name: str, **kw: Any) -> Path:
            out = root / name
            start = time.perf_counter()
            run = run_cohort(manifest, bundle, out, **kw)
            wall = time.perf_counter() - start
            assert run.counts["failed"] == 0, [o.error for o in run.failed]
            results["runs"][name] = {
                "wall_s": wall,
                "sessions_per_min": 60.0 * len(run.outcomes) / wall,
                "counts": run.counts,
                "executor": run.executor,
            }
            print(
                f"{name}: {wall:.1f} s ({60.0 * len(run.outcomes) / wall:.1f} sessions/min), {run.executor}"
            )
            return out

        serial = timed("serial")
        pool = timed("pool", workers=args.workers)
        start = time.perf_counter()
        with (
            LocalCluster(
                n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None
            ) as cl,
            Client(cl) as client,
        ):
            results["dask_cluster_start_s"] = time.perf_counter() - start
            dask = timed("dask", scheduler=client)
        start = time.perf_counter()
        rerun = run_cohort(manifest, bundle, serial)
        results["runs"]["cached rerun"] = {"wall_s": time.perf_counter() - start, "counts": rerun.counts}
        ref = results_of(serial)
        results["vs_serial"] = {
            "pool": compare_results(ref, results_of(pool)),
            "dask": compare_results(ref, results_of(dask)),
        }
        same = all(not c["differing"] for c in results["vs_serial"].values())
        results["results_identical"] = same

    r = results["runs"]
    results["pool_speedup"] = r["serial"]["wall_s"] / r["pool"]["wall_s"]
    results["dask_overhead"] = r["dask"]["wall_s"] / r["pool"]["wall_s"]
    print(
        f"{args.sessions} sessions ({width}x{height} px), {os.cpu_count()} CPUs: "
        f"{args.workers} local workers vs 1: speed-up {results['pool_speedup']:.2f}x; "
        f"Dask LocalCluster ({args.workers} workers) / local pool: {results['dask_overhead']:.2f}x wall "
        f"(cluster start {results['dask_cluster_start_s']:.1f} s, not counted); "
        f"cached rerun {r['cached rerun']['wall_s']:.2f} s; "
        "results identical across executors: "
        + ("yes" if results["results_identical"] else "NO")
        + "".join(
            f"; {name} vs serial: {len(c['differing'])}/{c['sessions']} sessions differ, "
            f"max confidence difference {c['max_confidence_diff']:.2g}"
            for name, c in results["vs_serial"].items()
        )
    )
    if args.out:
        args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

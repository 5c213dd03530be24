"""`spinefuse analyze` on a 10-s session: wall time by stage, real-time factor, peak memory.

    python benchmarks/bench_analyze.py [--seconds 10] [--frame-size 800x600] [--repeat 2] [--out r.json]

A SIMULATED session of about `--seconds` (20 mm/s, 30 fps frames of the paper's 800×600 grabber, F/T at
500 Hz, pose at 100 Hz) is analysed end to end (open, hash, force signal, frame scoring, ultrasound
signal, the three localisers with the fusion reliance passes, the report files) in a fresh process per
run, with two bundles of the same architectures as trained ones (the weights do not change the cost):
the paper's ResNet18 input (224 px) and the default bundle's (64 px). Baselines in the same run:
real time (the session's duration: real-time factor = wall / duration, < 1 keeps up) and a bare read of
every frame from the file (`mcap` iteration, the least any analysis must do).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from common import make_bundle

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
from spinefuse.analyze import analyze_session
from spinefuse.fusion.bundle import load_bundle
from spinefuse.report import write_report
t0 = time.perf_counter()
bundle = load_bundle(sys.argv[2])
load_s = time.perf_counter() - t0
t0 = time.perf_counter()
analysis = analyze_session(sys.argv[1], bundle)
analyze_s = time.perf_counter() - t0
t0 = time.perf_counter()
write_report(analysis, Path(sys.argv[3]))
report_s = time.perf_counter() - t0
print(json.dumps({"load_models_s": load_s, "analyze_s": analyze_s, "report_s": report_s,
                  "stages_s": analysis.timings_s, "duration_s": analysis.duration_s,
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

BARE = r"""
import sys, time, resource
from mcap.reader import make_reader
t0 = time.perf_counter()
n = 0
with open(sys.argv[1], "rb") as f:
    for _schema, _channel, message in make_reader(f).iter_messages():
        n += len(message.data)
print(time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--frame-size", default="800x600")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()

    import numpy as np

    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.dynamics import ScanProtocol
    from spinefuse.sim.session import SimulationConfig, simulate_session

    width, height = (int(v) for v in args.frame_size.lower().split("x"))
    speed = 20.0
    protocol = ScanProtocol(speed_mm_s=speed, length_mm=speed * (args.seconds - 1.5 - speed / 80.0))
    results: dict[str, Any] = {"machine": platform.platform(), "cpus": os.cpu_count(), "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        session = root / "session.mcap"
        subject = sample_subject(np.random.default_rng(3), "bench")
        simulate_session(
            subject, session, config=SimulationConfig(protocol=protocol, frame_size=(width, height)), seed=3
        )
        results["session_mib"] = session.stat().st_size / 2**20
        bundles = {f"resnet18 {px} px": make_bundle(root / f"b{px}", px) for px in (224, 64)}
        bare = []
        for _ in range(args.repeat):
            out = subprocess.run(
                [sys.executable, "-c", BARE, str(session)], capture_output=True, text=True, check=True
            )
            bare.append(float(out.stdout.split()[0]))
        results["bare_read_s"] = min(bare)
        for name, bundle in bundles.items():
            runs = []
            for k in range(args.repeat):
                t0 = time.perf_counter()
                out = subprocess.run(
                    [sys.executable, "-c", CHILD, str(session), str(bundle), str(root / f"report-{k}")],
                    capture_output=True,
                    text=True,
                    check=True,
                )
                doc = json.loads(out.stdout.strip().splitlines()[-1])
                doc["process_wall_s"] = time.perf_counter() - t0
                runs.append(doc)
            best = min(runs, key=lambda r: r["analyze_s"] + r["report_s"])
            total = best["analyze_s"] + best["report_s"]
            best["total_s"] = total
            best["real_time_factor"] = total / best["duration_s"]
            best["vs_bare_read"] = total / results["bare_read_s"]
            results["runs"][name] = best
    print(
        f"session {results['session_mib']:.0f} MiB; bare read of every message {results['bare_read_s']:.3f} s"
    )
    for name, r in results["runs"].items():
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r["stages_s"].items() if k not in ("signals",))
        print(
            f"{name}: {r['duration_s']:.1f} s session analysed in {r['total_s']:.2f} s "
            f"(real-time factor {r['real_time_factor']:.2f}, {r['vs_bare_read']:.1f}x the bare read; "
            f"report files {r['report_s']:.2f} s; models loaded in {r['load_models_s']:.2f} s, not counted); "
            f"peak RSS {r['peak_rss_mib']:.0f} MiB; stages [s]: {stages}"
        )
    if args.out:
        args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

"""Simulator speed: simulated seconds per wall second for a paper-size session, and where the time goes.

    python benchmarks/bench_sim.py [--frame-size 800x600] [--repeat 2] [--out results.json]

Target: >= 5 simulated seconds per wall second at 800x600, 30 fps, on a 2-core machine. The stage split
times the pieces separately on the same subject: the scan physics, rendering one frame, serialising and
writing one frame, and the whole session end to end (which is what the ratio uses).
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

import numpy as np

from spinefuse.io.writer import SessionWriter
from spinefuse.sim.anatomy import cross_section, sample_subject
from spinefuse.sim.bmode import BModeRenderer
from spinefuse.sim.bmode_config import BModeConfig
from spinefuse.sim.corruptions import CorruptionRates
from spinefuse.sim.dynamics import ScanProtocol, simulate_scan
from spinefuse.sim.session import SimulationConfig, simulate_session

TARGET = 5.0


def _best(fn: Any, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frame-size", default="800x600")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    width, height = (int(v) for v in args.frame_size.split("x"))
    subject = sample_subject(np.random.default_rng(0), "BENCH", bmi=24.0)
    protocol = ScanProtocol(force_setpoint_n=15.0, speed_mm_s=20.0)
    config = SimulationConfig(
        protocol=protocol, frame_size=(width, height), corruptions=CorruptionRates.preset("paper")
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        result = simulate_session(subject, path, config=config, seed=1)  # warm-up, and the duration
        total = _best(lambda: simulate_session(subject, path, config=config, seed=1), args.repeat)
        size_mb = path.stat().st_size / 1e6
        physics = _best(lambda: simulate_scan(subject, protocol, rng=np.random.default_rng(1)), args.repeat)
        renderer = BModeRenderer(BModeConfig(width_px=width, height_px=height), seed=1)
        sections = [cross_section(subject, s, 4.0) for s in np.linspace(0, subject.span_mm, 60)]
        render = _best(lambda: [renderer.render(s) for s in sections], args.repeat) / len(sections)
        image = renderer.render(sections[10])
        writer_path = Path(tmp) / "frames.mcap"

        def write_frames() -> None:
            with SessionWriter(writer_path) as w:
                for i in range(60):
                    w.write_frame(i * 33_333_333, image)

        write = _best(write_frames, args.repeat) / 60
    frames = result.n_frames
    ratio = result.duration_s / total
    report = {
        "date": time.strftime("%Y-%m-%d"),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform()},
        "frame_size": [width, height],
        "simulated_s": result.duration_s,
        "frames": frames,
        "wall_s": total,
        "simulated_s_per_wall_s": ratio,
        "target": TARGET,
        "met": ratio >= TARGET,
        "file_mb": size_mb,
        "stages_s": {
            "physics": physics,
            "render_all_frames": render * frames,
            "write_all_frames": write * frames,
            "rest (pose, wrench, metadata, corruption draws)": max(
                0.0, total - physics - (render + write) * frames
            ),
        },
        "per_frame_ms": {"render": render * 1e3, "serialise_and_write": write * 1e3},
    }
    print(
        f"{width}x{height}: {result.duration_s:.1f} simulated s ({frames} frames, {size_mb:.0f} MB) in "
        f"{total:.2f} wall s -> {ratio:.1f} simulated s per wall s (target >= {TARGET:g}: "
        f"{'met' if ratio >= TARGET else 'TARGET MISSED'})"
    )
    for stage, seconds in report["stages_s"].items():
        print(f"  {stage:<48} {seconds:6.2f} s  ({100 * seconds / total:4.0f} %)")
    print(f"  per frame: render {render * 1e3:.2f} ms, serialise + write {write * 1e3:.2f} ms")
    if args.out:
        args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()

"""GPU real-time factor of frame scoring and of `spinefuse analyze`: 224-px ResNet18 and the shipped bundle.

    python benchmarks/bench_gpu.py [--seconds 60] [--frame-size 800x600] [--repeat 3] [--workdir DIR]
        [--out r.json]

Needs a CUDA GPU visible to torch (it says so and exits 0 otherwise). A SIMULATED session (as in
`bench_analyze.py`) is scored with the torch backend on the GPU (`ScoringConfig(device='cuda')`: batches of
`gpu_batch_size` frames stacked raw in pinned memory, copied asynchronously, resized and normalised on the
GPU), at the default stride 3 and at stride 1, after a warm-up; then analysed end to end in-process
(`analyze_session` + `write_report`, models loaded first) and by the command line in a fresh process. The
CPU torch path on the same machine is the baseline of the same run (stride 3, 224 px, a 10-s slice).

Real-time factor here = the session's duration / wall time (higher is faster; the issue's target: at
least 100× for the analysis on a GPU). Probabilities of the GPU and CPU paths are compared (max |Δ|).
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

from bench_analyze import analyze_run, simulate
from common import make_bundle


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--frame-size", default="800x600")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "spinefuse-bench-gpu")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()

    import numpy as np
    import torch

    if not torch.cuda.is_available():
        print("no CUDA GPU visible to torch: nothing measured")
        return
    from spinefuse.analyze import AnalyzeOptions, analyze_session
    from spinefuse.fusion.bundle import load_bundle
    from spinefuse.io import open_session
    from spinefuse.models.scoring import score_frames
    from spinefuse.models.scoring_config import ScoringConfig
    from spinefuse.report import write_report

    width, height = (int(v) for v in args.frame_size.lower().split("x"))
    root = args.workdir
    root.mkdir(parents=True, exist_ok=True)
    os.environ["SPINEFUSE_EXPORT_CACHE"] = str(root / "export")
    session_path = root / f"session-{args.seconds:g}s-{width}x{height}.mcap"
    generated = simulate(session_path, args.seconds, (width, height))
    session = open_session(session_path)
    assert session.frames is not None
    duration = float(session.summary().get("duration_s") or 0.0)
    results: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "gpu": torch.cuda.get_device_name(0),
            "torch": str(torch.__version__),
        },
        "session": {"duration_s": duration, "frames": len(session.frames), "generated_s": generated},
        "bundles": {},
    }
    print(f"{results['machine']['gpu']}; session {duration:.1f} s, {len(session.frames)} frames", flush=True)
    from spinefuse.fusion.bundle import SHIPPED_BUNDLE

    for px, bundle_dir in (("224", root / "bundle-224"), ("shipped", SHIPPED_BUNDLE)):
        if not (bundle_dir / "bundle.json").is_file():
            make_bundle(bundle_dir, 224)
        bundle = load_bundle(bundle_dir)
        model = bundle.frame_model
        assert model is not None
        out: dict[str, Any] = {}
        for stride in (3, 1):
            config = ScoringConfig(device="cuda", stride=stride)
            score_frames(model, session.frames[:256], config)  # warm-up: cuDNN, allocator
            best = float("inf")
            for _ in range(args.repeat):
                torch.cuda.synchronize()
                start = time.perf_counter()
                gpu = score_frames(model, session.frames, config)
                torch.cuda.synchronize()
                best = min(best, time.perf_counter() - start)
            out[f"scoring_stride{stride}"] = {
                "wall_s": best,
                "real_time_factor": duration / best,
                "scored_f_per_s": len(gpu) / best,
                "stream_f_per_s": len(session.frames) / best,
            }
            print(
                f"{px} bundle, stride {stride}: scoring {best:.3f} s = {duration / best:.0f}x real time "
                f"({len(gpu) / best:.0f} scored frames/s)",
                flush=True,
            )
        # the CPU torch path on the same machine, same frames (a slice): baseline and agreement
        part = session.frames[: min(len(session.frames), 300)]
        start = time.perf_counter()
        cpu = score_frames(model, part, ScoringConfig(device="cpu", backend="torch"))
        cpu_s = time.perf_counter() - start
        gpu_part = score_frames(model, part, ScoringConfig(device="cuda"))
        out["cpu_torch_slice"] = {"frames": len(part), "wall_s": cpu_s, "stream_f_per_s": len(part) / cpu_s}
        out["max_abs_dp_gpu_vs_cpu"] = float(np.max(np.abs(gpu_part.probability - cpu.probability)))
        # the whole analysis in-process (models loaded), and the command line in a fresh process
        best = float("inf")
        for k in range(args.repeat):
            start = time.perf_counter()
            analysis = analyze_session(session_path, bundle, AnalyzeOptions(ScoringConfig(device="cuda")))
            write_report(analysis, root / f"report-{px}-{k}")
            best = min(best, time.perf_counter() - start)
        out["analysis_in_process"] = {
            "wall_s": best,
            "real_time_factor": duration / best,
            "stages_s": analysis.timings_s,
        }
        run = analyze_run(session_path, bundle_dir, "auto", root / f"cli-report-{px}", dict(os.environ))
        out["cli_process"] = run | {"real_time_factor": duration / run["process_wall_s"]}
        print(
            f"{px} bundle: analysis in-process {best:.2f} s = {duration / best:.0f}x real time; command line "
            f"{run['process_wall_s']:.2f} s = {duration / run['process_wall_s']:.1f}x (backend "
            f"{run['backend']}); GPU vs CPU max |dp| {out['max_abs_dp_gpu_vs_cpu']:.2e}",
            flush=True,
        )
        results["bundles"][px] = out
    rtf = results["bundles"]["224"]["analysis_in_process"]["real_time_factor"]
    if rtf < 100:
        print(f"TARGET MISSED: analysis at 224 px on the GPU {rtf:.0f}x real time < 100x")
    if args.out:
        args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

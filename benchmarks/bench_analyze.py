"""The whole `spinefuse analyze` process on a SIMULATED session, per frame-CNN backend, against torch eager.

    python benchmarks/bench_analyze.py [--seconds 60] [--short-seconds 10] [--frame-size 800x600]
        [--repeat 1] [--backends auto,onnxruntime,torch] [--precisions fp32,int8] [--skip-shipped]
        [--calibration-frames 64] [--workdir DIR] [--out r.json]

A SIMULATED session of about `--seconds` (20 mm/s, 30 fps frames of the paper's 800×600 grabber, F/T at
500 Hz, pose at 100 Hz) is analysed by the command line (`spinefuse analyze S --models B --out R`) in a
fresh process per run: start-up, loading the models, opening, hashing, both signals with frame scoring
(default stride 3), the three localisers with the fusion reliance passes and the five report files. Bundles
with untrained weights of the real architectures (the weights do not change the cost): ResNet18 at the
paper's 224 px with the paper's MS-TCNs; and the bundle shipped in the package (its 48-px compact CNN).

Targets (ratios measured in the same run, printed as `TARGET MISSED: ...` when missed):

* the whole process with the automatic backend, 224 px, at most 0.2× the session's duration;
* frame scoring at least 2× faster than with `--backend torch` (torch eager, batch norms folded,
  channels-last: the path before this benchmark's backends) in the same run, counted without setting up
  the runner (`make_runner`: importing torch and building the module, or compiling the export), which is
  reported beside it; the ratio of the whole `signals.frame_scoring` stage is reported too;
* peak memory (VmHWM of the process) of the `--seconds` session within 1.3× that of the `--short-seconds`
  one (same bundle and backend).

Sessions are cached in `--workdir` (default `$TMPDIR/spinefuse-bench-analyze`), as are the ONNX exports
(made once per weights before the timed runs, their time reported). With `int8` among `--precisions` the
224-px bundle is first quantised by the command line (`spinefuse train quantize B --calibration S
--frames N`, on the short session; kept in the bundle) and the 224-px runs are repeated with
`--precision int8`. The targets are checked for each precision; the torch fp32 run is the baseline of both.
The accuracy cost of int8 is not measured here (untrained weights): `spinefuse train quantize --test`
measures it on labelled recordings.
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

from common import make_bundle, report_targets

GENERATOR_VERSION = 1
CLI = r"""
import time
T0 = time.perf_counter()
import atexit, json, os, sys
marks = {}
def _done():
    hwm = next(l.split()[1] for l in open("/proc/self/status") if l.startswith("VmHWM"))
    cpu = os.times()
    marks.update(in_process_s=time.perf_counter() - T0, vmhwm_mib=int(hwm) / 1024,
                 process_cpu_s=cpu.user + cpu.system, torch_imported="torch" in sys.modules)
    with open(os.environ["BENCH_MARKS"], "w") as f:
        json.dump(marks, f)
atexit.register(_done)
import spinefuse.fusion.bundle as bundle_module
import spinefuse.report as report_module
def _timed(name, fn):
    def wrapper(*a, **k):
        t, c = time.perf_counter(), time.process_time()
        try:
            return fn(*a, **k)
        finally:
            marks[name] = time.perf_counter() - t
            marks[name.replace("_s", "_cpu_s")] = time.process_time() - c
    return wrapper
import spinefuse.models.scoring as scoring_module
scoring_module.score_frames = _timed("scoring_s", scoring_module.score_frames)
scoring_module.make_runner = _timed("runner_s", scoring_module.make_runner)
bundle_module.load_bundle = _timed("load_models_s", bundle_module.load_bundle)
report_module.write_report = _timed("report_s", report_module.write_report)
marks["imports_s"] = time.perf_counter() - T0
sys.argv = ["spinefuse", *sys.argv[1:]]
from spinefuse_cli.main import run
run()
"""


def simulate(path: Path, seconds: float, frame_size: tuple[int, int]) -> float:
    """Write the session of `seconds` to `path` unless cached; its generation time [s] (0 if cached)."""
    if path.is_file():
        return 0.0
    import numpy as np

    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.dynamics import ScanProtocol
    from spinefuse.sim.session import SimulationConfig, simulate_session

    speed = 20.0
    protocol = ScanProtocol(speed_mm_s=speed, length_mm=speed * (seconds - 1.5 - speed / 80.0))
    start = time.perf_counter()
    tmp = path.with_name(f".{path.name}.partial")
    subject = sample_subject(np.random.default_rng(3), "bench")
    simulate_session(subject, tmp, config=SimulationConfig(protocol=protocol, frame_size=frame_size), seed=3)
    os.replace(tmp, path)
    return time.perf_counter() - start


def analyze_run(
    session: Path, bundle: Path, backend: str, out: Path, env: dict[str, str], precision: str = "fp32"
) -> dict[str, Any]:
    """One `spinefuse analyze` process; its marks, stage times and the backend and precision that ran."""
    marks = out.with_suffix(".marks.json")
    cmd = [sys.executable, "-c", CLI, "analyze", str(session), "--models", str(bundle), "--out", str(out)]
    cmd += ["--backend", backend, "--precision", precision]
    start = time.perf_counter()
    subprocess.run(cmd, env=env | {"BENCH_MARKS": str(marks)}, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - start
    doc = json.loads((out / "report.json").read_text())
    scoring = doc["signals"]["us"]["config"]["scoring"]
    run = json.loads(marks.read_text())
    run.update(
        process_wall_s=wall,
        duration_s=doc["session"]["duration_s"],
        stages_s=doc["timings_s"],
        frame_scoring_s=doc["timings_s"]["signals.frame_scoring"],
        backend=scoring["backend"],
        precision=scoring["precision"],
        backend_note=scoring["backend_note"],
    )
    run["real_time_factor"] = wall / run["duration_s"]
    run["scoring_steady_s"] = run["frame_scoring_s"] - run.get("runner_s", 0.0)
    return run


def prepare_exports(bundle: Path) -> dict[str, float]:
    """Export the bundle's frame CNN once (and compile it with OpenVINO once, filling its cache)."""
    from spinefuse.models.backends import OpenVinoRunner, available, export_onnx
    from spinefuse.models.loading import load_frame_model

    model = load_frame_model(bundle / "frame_cnn")
    size = model.preprocessing.input_size
    start = time.perf_counter()
    path = export_onnx(model, size)
    out = {"export_s": time.perf_counter() - start}
    if available("openvino"):
        start = time.perf_counter()
        OpenVinoRunner(path, model.preprocessing, os.cpu_count() or 1, "fp32")
        out["openvino_first_compile_s"] = time.perf_counter() - start
    return out


def quantize(bundle: Path, calibration: Path, frames: int, env: dict[str, str]) -> dict[str, Any]:
    """`spinefuse train quantize BUNDLE --calibration S --frames N` in a fresh process, unless the bundle
    already holds its int8 model; its wall time [s] (0 when it was there)."""
    if (bundle / "frame_cnn.int8.onnx").is_file():
        return {"quantize_s": 0.0, "frames": frames}
    cmd = [sys.executable, "-m", "spinefuse_cli.main", "train", "quantize", str(bundle)]
    cmd += ["--calibration", str(calibration), "--frames", str(frames)]
    start = time.perf_counter()
    subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return {"quantize_s": time.perf_counter() - start, "frames": frames}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--short-seconds", type=float, default=10.0)
    parser.add_argument("--frame-size", default="800x600")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--skip-shipped", action="store_true", help="only the 224-px bundle")
    parser.add_argument("--backends", default="auto,onnxruntime,torch")
    parser.add_argument("--precisions", default="fp32,int8", help="int8 quantises the 224-px bundle first")
    parser.add_argument("--calibration-frames", type=int, default=64)
    parser.add_argument(
        "--workdir", type=Path, default=Path(tempfile.gettempdir()) / "spinefuse-bench-analyze"
    )
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    width, height = (int(v) for v in args.frame_size.lower().split("x"))
    root = args.workdir
    root.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ) | {"SPINEFUSE_EXPORT_CACHE": str(root / "export")}
    os.environ["SPINEFUSE_EXPORT_CACHE"] = env["SPINEFUSE_EXPORT_CACHE"]
    results: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_before": os.getloadavg()},
        "sessions": {},
        "runs": {},
        "missed": [],
    }
    lengths = sorted(
        {args.seconds, args.short_seconds} if args.short_seconds < args.seconds else {args.seconds}
    )
    sessions = {}
    for seconds in lengths:
        path = root / f"session-{seconds:g}s-{width}x{height}-v{GENERATOR_VERSION}.mcap"
        gen = simulate(path, seconds, (width, height))
        sessions[seconds] = path
        results["sessions"][f"{seconds:g}"] = {"mib": path.stat().st_size / 2**20, "generated_s": gen}
        print(
            f"session {seconds:g} s: {path.stat().st_size / 2**20:.0f} MiB (generated in {gen:.1f} s)",
            flush=True,
        )
    from spinefuse.fusion.bundle import SHIPPED_BUNDLE

    bundles = {"224 px": root / "bundle-224", "shipped bundle": SHIPPED_BUNDLE}
    if not (bundles["224 px"] / "bundle.json").is_file():
        make_bundle(bundles["224 px"], 224)
    for label, bundle in bundles.items():
        results[f"exports_{label}"] = prepare_exports(bundle)
    precisions = args.precisions.split(",")
    calibration = sessions[min(lengths)]
    if "int8" in precisions:
        results["quantize_224 px"] = quantize(bundles["224 px"], calibration, args.calibration_frames, env)
    backends = args.backends.split(",")
    plan = [("224 px", b, "fp32", args.seconds) for b in backends]
    if "int8" in precisions:
        plan += [("224 px", b, "int8", args.seconds) for b in backends if b != "torch"]
    if not args.skip_shipped:
        plan += [("shipped bundle", b, "fp32", args.seconds) for b in ("auto", "torch")]
    if args.short_seconds < args.seconds:
        plan += [("224 px", "auto", p, args.short_seconds) for p in precisions]
    for label, backend, precision, seconds in plan:
        folder = f"{label.replace(' ', '-')}-{backend}-{precision}"
        runs = [
            analyze_run(
                sessions[seconds], bundles[label], backend, root / f"report-{folder}-{k}", env, precision
            )
            for k in range(args.repeat)
        ]
        best = min(runs, key=lambda r: r["process_wall_s"])
        name = f"{label} {backend} {precision} {seconds:g} s"
        results["runs"][name] = best
        print(
            f"{name}: process {best['process_wall_s']:.2f} s (RTF {best['real_time_factor']:.3f}; "
            f"imports {best['imports_s']:.2f}, models {best['load_models_s']:.2f}, frame scoring "
            f"{best['frame_scoring_s']:.2f} of which runner set-up {best.get('runner_s', 0):.2f}, "
            f"report files {best['report_s']:.2f}); "
            f"ran {best['backend']} {best['precision']}; CPU time [s]: process {best['process_cpu_s']:.1f}, "
            f"frame scoring {best['scoring_cpu_s']:.1f}; peak {best['vmhwm_mib']:.0f} MiB; "
            f"torch imported: {best.get('torch_imported')}",
            flush=True,
        )
    long = f"{args.seconds:g} s"
    targets: dict[str, Any] = {}
    torch_run = results["runs"].get(f"224 px torch fp32 {long}")
    for precision in precisions:
        auto = results["runs"].get(f"224 px auto {precision} {long}")
        if auto is None:
            continue
        rtf = auto["real_time_factor"]
        targets[f"process_rtf_{precision}"] = rtf
        if rtf > 0.2:
            results["missed"].append(f"whole process at 224 px, {precision}: {rtf:.3f}x duration > 0.2")
        if torch_run is not None:
            targets[f"scoring_stage_speedup_vs_torch_{precision}"] = (
                torch_run["frame_scoring_s"] / auto["frame_scoring_s"]
            )
            speedup = torch_run["scoring_steady_s"] / auto["scoring_steady_s"]
            targets[f"scoring_speedup_vs_torch_{precision}"] = speedup
            targets[f"scoring_cpu_ratio_torch_over_auto_{precision}"] = (
                torch_run["scoring_cpu_s"] / auto["scoring_cpu_s"]
            )
            targets[f"process_speedup_vs_torch_{precision}"] = (
                torch_run["process_wall_s"] / auto["process_wall_s"]
            )
            if speedup < 2.0:
                results["missed"].append(
                    f"frame scoring, {precision}: {speedup:.2f}x faster than torch eager < 2"
                )
        short = results["runs"].get(f"224 px auto {precision} {args.short_seconds:g} s")
        if short is not None:
            ratio = auto["vmhwm_mib"] / short["vmhwm_mib"]
            targets[f"memory_ratio_{precision}"] = ratio
            if ratio > 1.3:
                results["missed"].append(
                    f"peak memory {long} / {args.short_seconds:g} s, {precision}: {ratio:.3f} > 1.3"
                )
    shipped = results["runs"].get(f"shipped bundle auto fp32 {long}")
    if shipped is not None:
        targets["shipped_process_rtf"] = shipped["real_time_factor"]
    results["targets"] = targets
    print("ratios:", ", ".join(f"{k} {v:.3f}" for k, v in targets.items()))
    results["machine"]["load_after"] = os.getloadavg()
    report_targets(results, args.out)


if __name__ == "__main__":
    main()

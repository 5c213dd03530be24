"""The whole `spinefuse analyze` process on a SIMULATED session, per frame-CNN backend, against torch eager.

    python benchmarks/bench_analyze.py [--seconds 60] [--short-seconds 10] [--frame-size 800x600]
        [--repeat 1] [--backends auto,onnxruntime,torch] [--int8] [--workdir DIR] [--out r.json]

A SIMULATED session of about `--seconds` (20 mm/s, 30 fps frames of the paper's 800×600 grabber, F/T at
500 Hz, pose at 100 Hz) is analysed by the command line (`spinefuse analyze S --models B --out R`) in a
fresh process per run: start-up, loading the models, opening, hashing, both signals with frame scoring
(default stride 3), the three localisers with the fusion reliance passes and the five report files. Bundles
with untrained weights of the real architectures (the weights do not change the cost): ResNet18 at the
paper's 224 px with the paper's MS-TCNs; and the bundle shipped in the package (its 48-px compact CNN).

Targets (ratios measured in the same run, printed as `TARGET MISSED: ...` when missed):

* the whole process with the automatic backend, 224 px, at most 0.2× the session's duration;
* frame scoring (the `signals.frame_scoring` stage) at least 2× faster than with `--backend torch` (torch
  eager, batch norms folded, channels-last: the path before this benchmark's backends) in the same run;
* peak memory (VmHWM of the process) of the `--seconds` session within 1.3× that of the `--short-seconds`
  one (same bundle and backend).

Sessions are cached in `--workdir` (default `$TMPDIR/spinefuse-bench-analyze`), as are the ONNX exports
(made once per weights before the timed runs, their time reported). `--int8` adds the int8 section: frame
scoring speed of the int8 export at 224 px, and the frame accuracy of a ResNet18 trained briefly on
SIMULATED frames, fp32 vs int8, on held-out frames of another simulated subject.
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
                 process_cpu_s=cpu.user + cpu.system)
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


def analyze_run(session: Path, bundle: Path, backend: str, out: Path, env: dict[str, str]) -> dict[str, Any]:
    """One `spinefuse analyze` process; its marks, stage times and the backend that ran."""
    marks = out.with_suffix(".marks.json")
    cmd = [sys.executable, "-c", CLI, "analyze", str(session), "--models", str(bundle), "--out", str(out)]
    cmd += ["--backend", backend]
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
    return run


def prepare_exports(bundle: Path) -> dict[str, float]:
    """Export the bundle's frame CNN once (and compile it with OpenVINO once, filling its cache)."""
    from spinefuse.models.backends import OpenVinoRunner, available, export_onnx
    from spinefuse.models.scoring import load_frame_model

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


def int8_section(workdir: Path, session: Path, steps: int, px: int) -> dict[str, Any]:
    """int8 vs fp32: scoring speed at 224 px (untrained weights) and frame accuracy of a trained model."""
    import numpy as np
    import torch
    from bench_score import _frames_of
    from torch import nn

    from spinefuse.io import open_session
    from spinefuse.models.backends import CPU_ORDER, available, quantize_frame_model
    from spinefuse.models.checkpoint import save_checkpoint
    from spinefuse.models.frames import CLASSES, Preprocessing, build_frame_model
    from spinefuse.models.scoring import ScoringConfig, load_frame_model, score_frames
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.corruptions import CorruptionRates
    from spinefuse.sim.dynamics import ScanProtocol
    from spinefuse.sim.session import SimulationConfig, simulate_session

    backends = [b for b in CPU_ORDER if b != "torch" and available(b)]
    out: dict[str, Any] = {"speed": {}, "accuracy": {}}
    # 1. speed at 224 px on the benchmark session's frames (calibrated on 64 of them)
    frames = open_session(session).frames
    assert frames is not None
    cnn = load_frame_model(make_bundle(workdir / "int8-224", 224) / "frame_cnn")
    start = time.perf_counter()
    step = max(1, len(frames) // 64)
    quantize_frame_model(cnn, [frames[i].image for i in range(0, len(frames), step)][:64])
    out["speed"]["quantise_s"] = time.perf_counter() - start
    part = frames[: min(len(frames), 360)]  # 120 scored frames at stride 3
    for backend in ["torch", *backends]:
        for precision in ("fp32", "int8") if backend != "torch" else ("fp32",):
            config = ScoringConfig(backend=backend, precision=precision)  # type: ignore[arg-type]
            score_frames(cnn, part[:12], config)  # warm-up: compile, first batch
            start = time.perf_counter()
            scores = score_frames(cnn, part, config)
            wall = time.perf_counter() - start
            key = f"{backend} {precision}"
            out["speed"][key] = {"scored_frames": len(scores), "scored_f_per_s": len(scores) / wall}
            print(f"int8 speed, 224 px: {key}: {len(scores) / wall:.1f} scored frames/s", flush=True)
    # 2. accuracy: ResNet18 trained `steps` Adam steps at `px` on 3 simulated subjects, tested on a 4th
    rng = np.random.default_rng(0)
    paths = []
    for seed in range(4):
        path = workdir / f"int8-train{seed}.mcap"
        if not path.is_file():
            config = SimulationConfig(
                frame_size=(400, 300),
                corruptions=CorruptionRates.preset("paper"),
                protocol=ScanProtocol(force_setpoint_n=15.0),
            )
            simulate_session(
                sample_subject(np.random.default_rng(100 + seed), f"T{seed}"),
                path,
                config=config,
                seed=100 + seed,
            )
        paths.append(path)
    train_images: list[Any] = []
    train_classes = []
    for path in paths[:3]:
        images, classes = _frames_of(path, 70, rng)
        train_images += images
        train_classes.append(classes)
    y_train = torch.from_numpy(np.concatenate(train_classes))
    test_images, test_classes = _frames_of(paths[3], 100, rng)
    prep = Preprocessing(input_size=(px, px))
    x_train = prep.batch(train_images)
    torch.manual_seed(0)
    model = build_frame_model("resnet18")
    optimiser = torch.optim.Adam(model.parameters(), lr=5e-4)
    order = torch.Generator().manual_seed(0)
    start = time.perf_counter()
    model.train()
    for _ in range(steps):
        idx = torch.randint(0, len(y_train), (16,), generator=order)
        optimiser.zero_grad()
        nn.functional.cross_entropy(model(x_train[idx]), y_train[idx]).backward()
        optimiser.step()
    out["accuracy"].update(
        train_frames=len(y_train),
        test_frames=len(test_classes),
        steps=steps,
        input_px=px,
        train_s=time.perf_counter() - start,
        data="SIMULATED",
    )
    side = {"architecture": "resnet18", "classes": list(CLASSES), "preprocessing": prep.to_dict()}
    trained = load_frame_model(save_checkpoint(workdir / f"int8-trained-{px}" / "cnn", model.eval(), side))
    calibration = train_images[::4]  # 105 training frames; the test subject is never seen
    quantize_frame_model(trained, calibration)
    out["accuracy"]["calibration_frames"] = len(calibration)
    from spinefuse.io.session import CallableFrameSource, FrameStream

    t = np.arange(len(test_images), dtype=np.int64) * 33_333_333
    stream = FrameStream(CallableFrameSource(t, lambda i: test_images[i]))
    probs = {}
    for backend in ["torch", *backends]:
        for precision in ("fp32", "int8") if backend != "torch" else ("fp32",):
            config = ScoringConfig(stride=1, backend=backend, precision=precision)  # type: ignore[arg-type]
            p = score_frames(trained, stream, config).probability
            key = f"{backend} {precision}"
            probs[key] = p
            acc = float(np.mean((p > 0.5) == (test_classes == 1)))
            out["accuracy"][key] = {
                "test_accuracy": acc,
                "max_abs_dp_vs_torch": float(np.max(np.abs(p - probs["torch fp32"]))),
            }
            print(f"int8 accuracy ({px} px, SIMULATED held-out subject): {key}: {acc:.3f}", flush=True)
    return out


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
    parser.add_argument("--int8", action="store_true")
    parser.add_argument("--int8-only", action="store_true", help="only the int8 section")
    parser.add_argument("--int8-steps", type=int, default=60)
    parser.add_argument("--int8-px", type=int, default=128)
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
    if args.int8_only:
        results["int8"] = int8_section(root, sessions[args.seconds], args.int8_steps, args.int8_px)
        if args.out:
            args.out.write_text(json.dumps(results, indent=2) + "\n")
        return
    backends = args.backends.split(",")
    plan = [("224 px", b, args.seconds) for b in backends]
    if not args.skip_shipped:
        plan += [("shipped bundle", b, args.seconds) for b in ("auto", "torch")]
    if args.short_seconds < args.seconds:
        plan.append(("224 px", "auto", args.short_seconds))
    for label, backend, seconds in plan:
        folder = label.replace(" ", "-")
        runs = [
            analyze_run(
                sessions[seconds], bundles[label], backend, root / f"report-{folder}-{backend}-{k}", env
            )
            for k in range(args.repeat)
        ]
        best = min(runs, key=lambda r: r["process_wall_s"])
        name = f"{label} {backend} {seconds:g} s"
        results["runs"][name] = best
        print(
            f"{name}: process {best['process_wall_s']:.2f} s (RTF {best['real_time_factor']:.3f}; "
            f"imports "
            f"{best['imports_s']:.2f}, models {best['load_models_s']:.2f}, frame scoring "
            f"{best['frame_scoring_s']:.2f}, report files {best['report_s']:.2f}); "
            f"backend {best['backend']}; CPU time [s]: process {best['process_cpu_s']:.1f}, frame scoring "
            f"{best['scoring_cpu_s']:.1f}; "
            f"peak {best['vmhwm_mib']:.0f} MiB",
            flush=True,
        )
    long = f"{args.seconds:g} s"
    auto = results["runs"][f"224 px auto {long}"]
    targets: dict[str, Any] = {"process_rtf": auto["real_time_factor"]}
    if auto["real_time_factor"] > 0.2:
        results["missed"].append(f"whole process at 224 px: {auto['real_time_factor']:.3f}x duration > 0.2")
    if f"224 px torch {long}" in results["runs"]:
        torch_run = results["runs"][f"224 px torch {long}"]
        speedup = torch_run["frame_scoring_s"] / auto["frame_scoring_s"]
        targets["scoring_speedup_vs_torch"] = speedup
        targets["process_speedup_vs_torch"] = torch_run["process_wall_s"] / auto["process_wall_s"]
        targets["scoring_cpu_ratio_torch_over_auto"] = torch_run["scoring_cpu_s"] / auto["scoring_cpu_s"]
        targets["process_cpu_s_over_duration"] = auto["process_cpu_s"] / auto["duration_s"]
        if speedup < 2.0:
            results["missed"].append(f"frame scoring {speedup:.2f}x faster than torch eager < 2")
    if args.short_seconds < args.seconds:
        short = results["runs"][f"224 px auto {args.short_seconds:g} s"]
        ratio = auto["vmhwm_mib"] / short["vmhwm_mib"]
        targets["memory_ratio"] = ratio
        if ratio > 1.3:
            results["missed"].append(f"peak memory {long} / {args.short_seconds:g} s = {ratio:.3f} > 1.3")
    results["targets"] = targets
    print("ratios:", ", ".join(f"{k} {v:.3f}" for k, v in targets.items()))
    if args.int8:
        results["int8"] = int8_section(root, sessions[args.seconds], args.int8_steps, args.int8_px)
    results["machine"]["load_after"] = os.getloadavg()
    for line in results["missed"]:
        print(f"TARGET MISSED: {line}")
    if args.out:
        args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

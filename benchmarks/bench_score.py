"""Frame-scoring speed on this CPU, and what the speed-ups cost in accuracy.

    python benchmarks/bench_score.py [--frames 24] [--naive-frames 6] [--sizes 224,128] [--repeat 2]
        [--archs resnet18,densenet121,vgg11_bn] [--accuracy] [--train-steps 60] [--out results.json]

1. Throughput, per architecture and input size, on 800×600 frames of a simulated session read back from
   MCAP (decoding and preprocessing included): `score_frames` at stride 1 (frames scored per second) and at
   the default stride (stream frames per second), against a naive per-frame eager loop in the same run
   (batch 1, autograd on, no inference_mode, no batch-norm folding). Real-time factor = stream frames per
   second / 30 fps. Target: >= 1x real time at the default configuration (ResNet18, the checkpoint's 224 px,
   default stride) on a 2-core CPU.
2. Stride cost: the low-passed ultrasound signal from every k-th frame (k = 1, 2, 3, 5, 10) against every
   frame, (a) for a deterministic stand-in scorer on simulated 20 mm/s sessions, (b) for the authors' real
   per-frame CNN probabilities of the CSV scan (../shared/external/spine-us), subsampled.
3. Input-size cost: (a) the same (untrained) weights at 224 px and at the smaller size: probabilities differ
   (meaningless for untrained weights, reported for completeness); (b) with --accuracy, a ResNet18 trained
   from random init for --train-steps steps at each size on simulated frames, test-subject frame accuracy.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from spinefuse.io import open_session
from spinefuse.io.session import FrameStream, Session
from spinefuse.models.frame_model import FrameModel
from spinefuse.models.frames import CLASSES, IMAGENET_MEAN, IMAGENET_STD, Preprocessing, build_frame_model
from spinefuse.models.scoring import score_frames
from spinefuse.models.scoring_config import DEFAULT_STRIDE, ScoringConfig
from spinefuse.signals.grid import fit_spine_axis, make_grid, position_along_mm
from spinefuse.signals.ultrasound import (
    UltrasoundFilterConfig,
    ultrasound_signal,
    ultrasound_signal_from_scores,
)
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.corruptions import CorruptionRates
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.session import SimulationConfig, simulate_session

FPS = 30.0
STRIDES = (1, 2, 3, 5, 10)
FILTERS = ("paper", "spatial")
MATCH_MM = 10.0
"""A peak of the strided signal within this distance [mm] of a peak of the full signal matches it."""
EXTERNAL_CSV = (
    Path(__file__).resolve().parents[2] / "shared" / "external" / "spine-us" / "Move_thread_output0.csv"
)


def _timed(model: FrameModel, frames: FrameStream, config: ScoringConfig, repeat: int) -> tuple[float, Any]:
    """Best wall time [s] of `score_frames` over `repeat` runs, and its scores."""
    best, result = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        result = score_frames(model, frames, config)
        best = min(best, time.perf_counter() - start)
    return best, result


def _naive(model: FrameModel, frames: FrameStream) -> list[float]:
    """The loop one writes first: one frame at a time, autograd on, no inference mode."""
    out = []
    for frame in frames:
        x = model.preprocessing.batch([frame.image])
        logits = model.module(x)
        out.append(float(torch.softmax(logits, dim=1)[0, model.vertebra_index].detach()))
    return out


def throughput(session: Session, args: argparse.Namespace) -> list[dict[str, Any]]:
    assert session.frames is not None
    frames = session.frames
    rows = []
    for arch in args.archs:
        torch.manual_seed(0)
        module = build_frame_model(arch).eval()
        model = FrameModel(module, Preprocessing(), arch, CLASSES, {}, "untrained")
        probs: dict[int, Any] = {}
        for size in args.sizes:
            config = ScoringConfig(stride=1, input_size=(size, size))
            start = time.perf_counter()
            score_frames(model, frames[:4], config)  # warm-up; folds batch norms once per model
            prepare = time.perf_counter() - start
            n = args.frames
            t_scored, scores = _timed(model, frames[:n], config, args.repeat)
            strided = replace(config, stride=DEFAULT_STRIDE)
            n_stream = min(len(frames), n * DEFAULT_STRIDE)
            t_stream, _ = _timed(model, frames[:n_stream], strided, args.repeat)
            naive_model = replace(model, preprocessing=Preprocessing(input_size=(size, size)))
            naive_frames = frames[: args.naive_frames]
            _naive(naive_model, frames[:1])  # warm-up at batch 1
            start = time.perf_counter()
            naive_p = _naive(naive_model, naive_frames)
            t_naive = time.perf_counter() - start
            probs[size] = scores.probability
            scored_fps = n / t_scored
            row = {
                "architecture": arch,
                "input_px": size,
                "prepare_s": prepare,
                "scored_fps": scored_fps,
                "naive_fps": args.naive_frames / t_naive,
                "speedup_vs_naive": scored_fps / (args.naive_frames / t_naive),
                "realtime_stride1": scored_fps / FPS,
                "stride": DEFAULT_STRIDE,
                "effective_fps_computed": scored_fps * DEFAULT_STRIDE,
                "stream_fps_measured": n_stream / t_stream,
                "realtime_factor": n_stream / t_stream / FPS,
                "naive_vs_optimised_max_abs_p": float(
                    np.max(np.abs(np.asarray(naive_p) - scores.probability[: args.naive_frames]))
                ),
            }
            rows.append(row)
            print(
                f"{arch:12s} {size:4d} px  scored {scored_fps:6.1f} f/s  naive {row['naive_fps']:5.1f} f/s "
                f"(x{row['speedup_vs_naive']:.1f})  stride {DEFAULT_STRIDE}: "
                f"{row['stream_fps_measured']:6.1f} f/s = {row['realtime_factor']:.2f}x real time  "
                f"(stride 1: {row['realtime_stride1']:.2f}x)",
                flush=True,
            )
        if len(args.sizes) > 1:
            a, b = probs[args.sizes[0]], probs[args.sizes[1]]
            rows[-1]["untrained_p_diff_vs_first_size"] = {
                "mean_abs": float(np.mean(np.abs(a - b))),
                "max_abs": float(np.max(np.abs(a - b))),
                "p_std_first_size": float(np.std(a)),
            }
    return rows


class MeanIntensity(nn.Module):
    """Stand-in scorer: the vertebra logit falls with the mean gray of the window beneath the image centre."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        gray = (x[:, 0] * IMAGENET_STD[0] + IMAGENET_MEAN[0]) * 255.0
        z = (125.0 - gray[:, h // 4 : 3 * h // 4, 3 * w // 8 : 5 * w // 8].mean(dim=(1, 2))) / 5.0
        return torch.stack([torch.zeros_like(z), z], dim=1)


def _peaks_mm(signal: Any) -> np.ndarray[Any, Any]:
    from scipy.signal import find_peaks

    span = float(np.nanmax(signal.values) - np.nanmin(signal.values))
    peaks = find_peaks(
        np.nan_to_num(signal.values, nan=float(np.nanmin(signal.values))), prominence=0.1 * span
    )
    return np.asarray(signal.positions_mm[peaks[0]])


def _errors(base: Any, other: Any) -> dict[str, float]:
    both = base.valid & other.valid
    diff = np.abs(other.values - base.values)[both]
    span = float(np.nanmax(base.values) - np.nanmin(base.values))
    ref, got = _peaks_mm(base), _peaks_mm(other)
    shift = (
        np.abs(got[np.abs(got[None, :] - ref[:, None]).argmin(axis=1)] - ref)
        if len(got)
        else np.full(len(ref), 1e9)
    )
    matched = shift[shift <= MATCH_MM]
    return {
        "peaks": len(ref),
        "peaks_found": len(got),
        "peaks_matched": len(matched),
        "peak_shift_max_mm": float(matched.max()) if len(matched) else float("nan"),
        "peak_shift_median_mm": float(np.median(matched)) if len(matched) else float("nan"),
        "max_abs": float(diff.max()),
        "rms": float(np.sqrt(np.mean(diff**2))),
        "signal_range": span,
        "max_rel_range": float(diff.max() / span),
    }


def _fmt(errors: dict[int, dict[str, float]]) -> str:
    return ", ".join(
        f"k={k} max {e['max_abs']:.4f} ({e['max_rel_range']:.1%}) peaks {e['peaks_matched']}/{e['peaks']} "
        f"±{e['peak_shift_max_mm']:.0f} mm"
        for k, e in errors.items()
    )


def stride_cost(workdir: Path) -> dict[str, Any]:
    out: dict[str, Any] = {"filters": list(FILTERS), "simulated": [], "real_csv": None}
    stand_in = FrameModel(
        MeanIntensity().eval(), Preprocessing(input_size=(120, 160)), "stand-in", CLASSES, {}, ""
    )
    for seed, preset in ((1, "none"), (2, "paper"), (3, "paper"), (4, "none")):
        subject = sample_subject(np.random.default_rng(seed), f"B{seed}", bmi=21.0 + 2 * seed)
        config = SimulationConfig(frame_size=(160, 120), corruptions=CorruptionRates.preset(preset))
        path = workdir / f"stride{seed}.mcap"
        simulate_session(subject, path, config=config, seed=seed)
        session = open_session(path)
        assert session.frames is not None and session.pose is not None
        axis = fit_spine_axis(session.pose)
        s_mm = position_along_mm(axis, session.pose, session.frames.t_ns)
        grid = make_grid(position_along_mm(axis, session.pose, session.pose.t_ns))
        scores = {k: score_frames(stand_in, session.frames, ScoringConfig(stride=k)) for k in STRIDES}
        row: dict[str, Any] = {
            "seed": seed,
            "corruptions": preset,
            "frames": len(session.frames),
            "frame_to_frame_std": float(np.std(np.diff(scores[1].probability))),
        }
        for name in FILTERS:
            f = UltrasoundFilterConfig.preset(name)
            sig = {k: ultrasound_signal_from_scores(sc, s_mm, grid, f) for k, sc in scores.items()}
            row[name] = {k: _errors(sig[1], sig[k]) for k in STRIDES[1:]}
            print(f"stride, simulated seed {seed} ({preset}), filter {name}: " + _fmt(row[name]), flush=True)
        out["simulated"].append(row)
    if EXTERNAL_CSV.is_file():
        session = open_session(EXTERNAL_CSV)
        track = session.probability
        assert track is not None and session.pose is not None
        axis = fit_spine_axis(session.pose)
        s_mm = position_along_mm(axis, session.pose, track.t_ns)
        grid = make_grid(position_along_mm(axis, session.pose, session.pose.t_ns))
        t = (track.t_ns - track.t_ns[0]).astype(float)
        real: dict[str, Any] = {
            "frames": len(track),
            "frame_to_frame_std": float(np.std(np.diff(track.values))),
        }
        for name in FILTERS:
            f = UltrasoundFilterConfig.preset(name)
            base = ultrasound_signal(track.t_ns, track.values, s_mm, grid, f, source="precomputed")
            real["frame_rate_hz"] = base.config["effective"]["frame_rate_hz"]
            real["speed_mm_s"] = base.config["effective"]["cruise_speed_mm_s"]
            errors = {}
            for k in STRIDES[1:]:
                keep = np.zeros(len(track), dtype=bool)
                keep[::k] = True
                keep[-1] = True
                p = np.interp(t, t[keep], track.values[keep])  # what score_frames' interpolation gives
                errors[k] = _errors(
                    base, ultrasound_signal(track.t_ns, p, s_mm, grid, f, source="precomputed")
                )
            real[name] = errors
            print(f"stride, real CSV probabilities, filter {name}: " + _fmt(errors), flush=True)
        out["real_csv"] = real
    return out


def _labelled(
    session: Session, margin_ns: int = 50_000_000
) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """(frame indices, classes): vertebra inside a labelled level, gap between levels, edges left out."""
    assert session.frames is not None and session.labels is not None
    t = session.frames.t_ns
    levels = sorted(
        (seg.start_ns, seg.end_ns) for seg in session.labels.levels if seg.start_ns and seg.end_ns
    )
    cls = np.full(len(t), -1)
    cls[(t > levels[0][0]) & (t < levels[-1][1])] = 0
    for a, b in levels:
        cls[(t >= a) & (t <= b)] = 1
    edges = np.array([e for lv in levels for e in lv])
    cls[np.min(np.abs(t[:, None] - edges[None, :]), axis=1) < margin_ns] = -1
    keep = np.flatnonzero(cls >= 0)
    return keep, cls[keep]


def _frames_of(
    path: Path, per_class: int, rng: np.random.Generator
) -> tuple[list[Any], np.ndarray[Any, Any]]:
    session = open_session(path)
    assert session.frames is not None
    idx, cls = _labelled(session)
    chosen = np.sort(np.concatenate([rng.permutation(idx[cls == c])[:per_class] for c in (0, 1)]))
    images = [session.frames[int(i)].image for i in chosen]
    classes = np.array([cls[np.searchsorted(idx, i)] for i in chosen])
    return images, classes


def accuracy_cost(workdir: Path, sizes: list[int], steps: int) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    paths = []
    for seed in range(4):
        subject = sample_subject(np.random.default_rng(100 + seed), f"T{seed}")
        config = SimulationConfig(
            frame_size=(400, 300),
            corruptions=CorruptionRates.preset("paper"),
            protocol=ScanProtocol(force_setpoint_n=15.0),
        )
        path = workdir / f"train{seed}.mcap"
        simulate_session(subject, path, config=config, seed=100 + seed)
        paths.append(path)
    train_images, train_classes = [], []
    for path in paths[:3]:
        images, classes = _frames_of(path, 70, rng)
        train_images += images
        train_classes.append(classes)
    y_train = torch.from_numpy(np.concatenate(train_classes))
    test_images, test_classes = _frames_of(paths[3], 100, rng)
    y_test = torch.from_numpy(test_classes)
    out: dict[str, Any] = {
        "train_frames": len(y_train),
        "test_frames": len(y_test),
        "steps": steps,
        "batch": 16,
        "frame_px": [400, 300],
        "sizes": {},
    }
    trained = {}
    for size in sizes:
        prep = Preprocessing(input_size=(size, size))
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
        train_s = time.perf_counter() - start
        model.eval()
        with torch.inference_mode():
            pred = torch.cat(
                [model(prep.batch(test_images[i : i + 32])).argmax(1) for i in range(0, len(y_test), 32)]
            )
        acc = float((pred == y_test).float().mean())
        trained[size] = model
        out["sizes"][size] = {"test_accuracy": acc, "train_s": train_s}
        print(
            f"accuracy, resnet18 trained {steps} steps at {size} px: test frame accuracy {acc:.3f} "
            f"({train_s:.0f} s training)",
            flush=True,
        )
    if len(sizes) > 1:  # the large-size model scored at the small size (ScoringConfig.input_size override)
        big, small = sizes[0], sizes[1]
        prep = Preprocessing(input_size=(small, small))
        with torch.inference_mode():
            pred = torch.cat(
                [
                    trained[big](prep.batch(test_images[i : i + 32])).argmax(1)
                    for i in range(0, len(y_test), 32)
                ]
            )
        acc = float((pred == y_test).float().mean())
        out["override"] = {"trained_px": big, "scored_px": small, "test_accuracy": acc}
        print(f"accuracy, trained at {big} px, scored at {small} px: {acc:.3f}", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--frames", type=int, default=24, help="frames scored per measurement")
    parser.add_argument("--naive-frames", type=int, default=6)
    parser.add_argument("--sizes", default="224,128", help="input sizes [px], the first is the reference")
    parser.add_argument("--archs", default="resnet18,densenet121,vgg11_bn")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--accuracy", action="store_true", help="also train resnet18 at each size (~4 min)")
    parser.add_argument("--train-steps", type=int, default=60)
    parser.add_argument("--skip-stride", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    args.sizes = [int(v) for v in args.sizes.split(",")]
    args.archs = args.archs.split(",")
    started = time.perf_counter()
    result: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "load_avg_before": list(os.getloadavg()),
        },
        "default_stride": DEFAULT_STRIDE,
        "target_realtime_factor": 1.0,
    }
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        subject = sample_subject(np.random.default_rng(0), "BENCH", bmi=24.0)
        config = SimulationConfig(protocol=ScanProtocol(length_mm=60.0), frame_size=(800, 600))
        simulate_session(subject, workdir / "bench.mcap", config=config, seed=0)
        session = open_session(workdir / "bench.mcap")
        assert session.frames is not None
        args.frames = min(args.frames, len(session.frames) // DEFAULT_STRIDE)
        result["session"] = {"frames": len(session.frames), "frame_px": [800, 600]}
        result["throughput"] = throughput(session, args)
        if not args.skip_stride:
            result["stride"] = stride_cost(workdir)
        if args.accuracy:
            result["accuracy"] = accuracy_cost(workdir, args.sizes, args.train_steps)
    result["wall_s"] = time.perf_counter() - started
    result["machine"]["load_avg_after"] = list(os.getloadavg())
    default = [r for r in result["throughput"] if r["architecture"] == "resnet18" and r["input_px"] == 224]
    met = bool(default) and default[0]["realtime_factor"] >= 1.0
    result["target_met"] = met
    if default and not met:
        print(
            f"TARGET MISSED: resnet18 at 224 px, stride {DEFAULT_STRIDE}: "
            f"{default[0]['realtime_factor']:.2f}x real time"
        )
    print(f"total {result['wall_s']:.0f} s")
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()

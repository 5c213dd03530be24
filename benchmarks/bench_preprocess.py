"""Frame preprocessing and the level localisers in numpy (what analysis runs without torch) against torch.

    python benchmarks/bench_preprocess.py [--frames 32] [--repeat 7] [--threads 2] [--out r.json]

1. `Preprocessing.batch_array` (numpy; the OpenVINO and ONNX Runtime runners' `prepare`) vs
   `Preprocessing.batch` (torch `F.interpolate`; the torch runner's) on a batch of random 800×600 uint8
   frames, per input size: milliseconds per frame (median of `--repeat`) and the largest difference.
2. `NumpyMSTCN` vs the torch `MSTCN` (eval mode) of the paper's design on one sequence of T samples.

Both sides run in this process, alternating, torch with `--threads` intra-op threads. Ratios are printed as
torch time / numpy time (above 1: numpy is faster); no target, the point is that numpy is not slower.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _median_ms(fn: Callable[[], Any], repeat: int, per: int = 1) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times)) * 1e3 / per


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=32)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()

    import torch

    from spinefuse.models.frames import Preprocessing
    from spinefuse.models.mstcn import MSTCN
    from spinefuse.models.mstcn_numpy import MSTCNConfig, NumpyMSTCN

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (600, 800), dtype=np.uint8) for _ in range(args.frames)]
    results: dict[str, Any] = {"frames": args.frames, "threads": args.threads, "preprocess": {}, "mstcn": {}}
    for size in ((224, 224), (128, 128), (48, 48)):
        prep = Preprocessing(input_size=size)

        def with_torch(prep: Preprocessing = prep) -> Any:
            with torch.inference_mode():
                return prep.batch(frames).numpy()

        def with_numpy(prep: Preprocessing = prep) -> Any:
            return prep.batch_array(frames)

        diff = float(np.max(np.abs(with_torch() - with_numpy())))
        t_ms, n_ms = [], []
        for _ in range(args.repeat):  # alternating, so that a change in load hits both
            t_ms.append(_median_ms(with_torch, 1, args.frames))
            n_ms.append(_median_ms(with_numpy, 1, args.frames))
        row = {"torch_ms_per_frame": float(np.median(t_ms)), "numpy_ms_per_frame": float(np.median(n_ms))}
        row |= {"ratio_torch_over_numpy": row["torch_ms_per_frame"] / row["numpy_ms_per_frame"]}
        row |= {"max_abs_diff": diff}
        results["preprocess"][f"800x600->{size[0]}x{size[1]}"] = row
        print(
            f"preprocess 800x600 -> {size[0]}x{size[1]}: torch {row['torch_ms_per_frame']:.2f} ms/frame, "
            f"numpy {row['numpy_ms_per_frame']:.2f} ms/frame ({row['ratio_torch_over_numpy']:.2f}x), "
            f"max |diff| {diff:.1e}"
        )
    config = MSTCNConfig()
    torch.manual_seed(0)
    module = MSTCN(config).eval()
    network = NumpyMSTCN.from_state(config, {k: v.numpy() for k, v in module.state_dict().items()})
    for t in (300, 1000, 2000):
        x = rng.normal(size=(1, 2, t)).astype(np.float32)
        mask = np.ones((1, 1, t), dtype=np.float32)

        def run_torch(x: np.ndarray = x, mask: np.ndarray = mask) -> Any:
            with torch.inference_mode():
                return module(torch.from_numpy(x), torch.from_numpy(mask)).numpy()

        def run_numpy(x: np.ndarray = x, mask: np.ndarray = mask) -> Any:
            return network(x, mask)

        diff = float(np.max(np.abs(run_torch() - run_numpy())))
        t_ms = [_median_ms(run_torch, 1) for _ in range(args.repeat)]
        n_ms = [_median_ms(run_numpy, 1) for _ in range(args.repeat)]
        row = {"torch_ms": float(np.median(t_ms)), "numpy_ms": float(np.median(n_ms)), "max_abs_diff": diff}
        results["mstcn"][str(t)] = row
        print(
            f"MS-TCN T={t}: torch {row['torch_ms']:.1f} ms, numpy {row['numpy_ms']:.1f} ms, "
            f"max |diff| {diff:.1e}"
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
